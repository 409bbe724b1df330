"""Every GCS key produces the right command on the wire (Textual Pilot + real swarm link).

The vehicles are real swarm-link receivers on loopback (tests/gcs/linkswarm.py) that record the
commands they execute and ack them; the GCS app runs headless with its real link client.
"""

from __future__ import annotations

import math
from collections.abc import AsyncIterator

import numpy as np
import pytest
from textual.pilot import Pilot
from textual.screen import ModalScreen
from textual.widgets import Input

from cvpf import formation_offsets
from gcs.app import GcsApp
from gcs.dialogs import ConfirmDialog, GotoDialog
from swarmlink import KILL_CONFIRM, Command, CommandKind

from .linkswarm import LinkSwarm, swarm_config, wait_until

POSITIONS = {1: (0.0, 0.0), 2: (8.0, 0.0), 3: (16.0, 0.0)}

Ctx = tuple[GcsApp, Pilot[None], LinkSwarm]


@pytest.fixture
async def gcs(ports: object) -> AsyncIterator[Ctx]:
    cfg = swarm_config(ports)
    async with LinkSwarm(cfg) as swarm:
        app = GcsApp(cfg)
        async with app.run_test(size=(120, 36)) as pilot:
            await wait_until(lambda: app.client is not None, what="GCS link open")
            swarm.airborne(POSITIONS)
            swarm.stream()
            await wait_until(lambda: all(app.model.state(v) for v in POSITIONS), what="states")
            yield app, pilot, swarm


def new_commands(swarm: LinkSwarm, before: dict[int, int], vid: int) -> list[Command]:
    return swarm[vid].commands[before[vid]:]


async def press_for(ctx: Ctx, keys: tuple[str, ...], kind: CommandKind,
                    vids: tuple[int, ...] = (1, 2, 3)) -> dict[int, Command]:  # fmt: skip
    """Press keys; wait until each of `vids` executed a command of `kind`; return them."""
    app, pilot, swarm = ctx
    before = {v.vid: len(v.commands) for v in swarm.all()}
    await pilot.press(*keys)

    def got() -> bool:
        return all(any(c.kind is kind for c in new_commands(swarm, before, v)) for v in vids)

    log = app.screen_stack[0].query_one("#events").lines_text  # type: ignore[attr-defined]
    await wait_until(got, what=f"{kind.name} after {keys}; event log: {log[-5:]}")
    return {v: next(c for c in new_commands(swarm, before, v) if c.kind is kind) for v in vids}


async def test_takeoff_needs_confirmation_and_goes_to_all(gcs: Ctx) -> None:
    app, pilot, swarm = gcs
    await pilot.press("t")
    assert isinstance(app.screen, ConfirmDialog)
    await pilot.press("n")  # cancelled: nothing is sent
    await pilot.pause(0.2)
    assert all(CommandKind.TAKEOFF not in v.kinds() for v in swarm.all())
    cmds = await press_for(gcs, ("t", "y"), CommandKind.TAKEOFF)
    assert {c.altitude for c in cmds.values()} == {app.config.altitude}
    assert all(c.targets == () for c in cmds.values())
    assert "takeoff" in app.model.views()[0].last_ack


async def test_land_return_hold(gcs: Ctx) -> None:
    await press_for(gcs, ("l", "enter"), CommandKind.LAND)
    await press_for(gcs, ("r", "y"), CommandKind.RETURN)
    app, pilot, swarm = gcs
    await pilot.press("h")  # hold stops motion: no confirmation
    assert not isinstance(app.screen, ModalScreen)
    await wait_until(lambda: all(CommandKind.HOLD in v.kinds() for v in swarm.all()), what="HOLD")


def check_formation(cmd: Command, shape: str, spacing: float, heading: float) -> None:
    assert (cmd.shape, cmd.spacing, cmd.heading_deg) == (shape, spacing, heading)
    assert sorted(cmd.slots) == [1, 2, 3] and sorted(cmd.slots.values()) == [0, 1, 2]
    # target: the current centroid (no goto active)
    assert cmd.target is not None
    assert cmd.target == pytest.approx((8.0, 0.0))
    # slots minimise travel: the assignment is at least as good as every other permutation
    offs = formation_offsets(shape, 3, spacing, heading)
    pos = np.array([POSITIONS[v] for v in (1, 2, 3)])
    cost = sum(float(np.sum((pos[i] - offs[cmd.slots[v]] - pos.mean(0)) ** 2))
               for i, v in enumerate((1, 2, 3)))  # fmt: skip
    import itertools

    best = min(sum(float(np.sum((pos[i] - offs[p[i]] - pos.mean(0)) ** 2)) for i in range(3))
               for p in itertools.permutations(range(3)))  # fmt: skip
    assert cost == pytest.approx(best)


async def test_next_formation_and_select_formation(gcs: Ctx) -> None:
    app, _, _ = gcs
    cmds = await press_for(gcs, ("f", "y"), CommandKind.SET_FORMATION)
    check_formation(cmds[1], "triangle", 8.0, 0.0)  # config starts with line -> next: triangle
    assert len({(c.cmd_id, tuple(c.slots.items())) for c in cmds.values()}) == 1  # one broadcast
    # shift+f: pick from the list (line, column, triangle, wedge, circle, ...): 'circle'
    _, pilot, _ = gcs
    await pilot.press("F")
    await pilot.pause(0.1)
    shapes = app.screen.shapes  # type: ignore[attr-defined]
    keys = ("down",) * (shapes.index("circle") - shapes.index("triangle")) + ("enter", "y")
    cmds = await press_for(gcs, keys, CommandKind.SET_FORMATION)
    check_formation(cmds[2], "circle", 8.0, 0.0)


async def test_goto_dialog_then_formation_keeps_goto_target(gcs: Ctx) -> None:
    app, pilot, _ = gcs
    await pilot.press("g")
    assert isinstance(app.screen, GotoDialog)
    for field, value in (("x", "40"), ("y", "-12.5"), ("speed", "2")):
        inp = app.screen.query_one(f"#field-{field}", Input)
        inp.value = value
    cmds = await press_for(gcs, ("enter", "enter", "enter", "y"), CommandKind.GOTO)
    assert {(c.x, c.y, c.speed) for c in cmds.values()} == {(40.0, -12.5, 2.0)}
    # a formation change during a goto keeps the goto point as the target
    cmds2 = await press_for(gcs, ("f", "y"), CommandKind.SET_FORMATION)
    assert cmds2[1].target == (40.0, -12.5)


async def test_goto_dialog_rejects_bad_input(gcs: Ctx) -> None:
    app, pilot, swarm = gcs
    await pilot.press("g")
    app.screen.query_one("#field-x", Input).value = "east"
    app.screen.query_one("#field-speed", Input).focus()
    await pilot.press("enter")
    await pilot.pause(0.1)
    assert isinstance(app.screen, GotoDialog)  # still open, with the error shown
    assert "not a number" in str(app.screen.query_one("#error").render())
    await pilot.press("escape")
    await pilot.pause(0.1)
    assert all(CommandKind.GOTO not in v.kinds() for v in swarm.all())


async def test_spacing_dialog(gcs: Ctx) -> None:
    app, pilot, _ = gcs
    await pilot.press("s")
    app.screen.query_one("#field-spacing", Input).value = "12"
    app.screen.query_one("#field-heading_deg", Input).value = "90"
    app.screen.query_one("#field-heading_deg", Input).focus()
    cmds = await press_for(gcs, ("enter", "y"), CommandKind.SET_FORMATION)
    check_formation(cmds[3], "line", 12.0, 90.0)


async def test_params_editor_broadcasts_a_versioned_set(gcs: Ctx) -> None:
    app, pilot, _ = gcs
    await pilot.press("p")
    app.screen.query_one("#p-v_limit", Input).value = "2.5"
    app.screen.query_one("#p-zoom", Input).value = "0.5"  # >= v_limit / a_max
    cmds = await press_for(gcs, ("ctrl+s", "y"), CommandKind.SET_PARAMS)
    c = cmds[1]
    assert c.version == 1
    assert c.params["v_limit"] == 2.5 and c.params["zoom"] == 0.5
    assert c.params["k_velocity"] == app.config.cvpf.k_velocity
    # the next broadcast gets the next version
    await pilot.press("p")
    cmds = await press_for(gcs, ("ctrl+s", "y"), CommandKind.SET_PARAMS)
    assert cmds[2].version == 2


async def test_params_editor_refuses_invalid_values(gcs: Ctx) -> None:
    app, pilot, swarm = gcs
    await pilot.press("p")
    app.screen.query_one("#p-v_limit", Input).value = "-1"
    await pilot.press("ctrl+s")
    await pilot.pause(0.1)
    assert "v_limit" in str(app.screen.query_one("#error").render())
    await pilot.press("escape")
    assert all(CommandKind.SET_PARAMS not in v.kinds() for v in swarm.all())


async def test_vehicle_selection_targets_later_commands(gcs: Ctx) -> None:
    app, pilot, swarm = gcs
    await pilot.press("v", "down", "space", "enter")  # tick vehicle 2 only
    await pilot.pause(0.1)
    assert app.screen_stack[0].targets == (2,)  # type: ignore[attr-defined]
    cmds = await press_for(gcs, ("h",), CommandKind.HOLD, vids=(2,))
    assert cmds[2].targets == (2,)
    await pilot.pause(0.3)
    assert CommandKind.HOLD not in swarm[1].kinds() and CommandKind.HOLD not in swarm[3].kinds()
    await pilot.press("v", "a")  # back to all
    await press_for(gcs, ("h",), CommandKind.HOLD)


async def test_kill_is_a_deliberate_two_step(gcs: Ctx) -> None:
    app, pilot, swarm = gcs
    await pilot.press("ctrl+k")
    await pilot.press(*"KIL", "enter")  # wrong word: stays open, nothing sent
    await pilot.pause(0.2)
    assert isinstance(app.screen, ModalScreen)
    assert all(CommandKind.KILL not in v.kinds() for v in swarm.all())
    app.screen.query_one(Input).value = ""
    cmds = await press_for(gcs, (*"KILL", "enter"), CommandKind.KILL)
    assert all(c.confirm == KILL_CONFIRM for c in cmds.values())


async def test_rejection_reason_reaches_event_log_and_table(gcs: Ctx) -> None:
    app, _, swarm = gcs
    swarm[2].reject[CommandKind.TAKEOFF] = "not idle: formation"
    await press_for(gcs, ("t", "y"), CommandKind.TAKEOFF)
    log = app.screen.query_one("#events").lines_text  # type: ignore[attr-defined]
    await wait_until(lambda: any("rejected takeoff" in ln and "not idle" in ln for ln in log),
                     what="rejection in the event log")  # fmt: skip
    assert "not idle" in app.model.views()[1].last_ack


@pytest.mark.parametrize("key", ["ctrl+e", "f12"])
async def test_emergency_key_sends_land_all_without_confirmation(gcs: Ctx, key: str) -> None:
    app, _pilot, _ = gcs
    cmds = await press_for(gcs, (key,), CommandKind.LAND_ALL)
    assert all(c.targets == () for c in cmds.values())
    await wait_until(lambda: app.model.land_all is not None
                     and all(s is not None for s in app.model.land_all.values()),
                     what="land-all acks in the model")  # fmt: skip
    panel = app.screen.query_one("#land-all")
    assert panel.has_class("-active")


async def test_emergency_key_with_an_input_focused(gcs: Ctx) -> None:
    """ctrl+e is also Input's 'cursor to end': the app-level priority binding must win."""
    app, pilot, _ = gcs
    await pilot.press("g")
    assert isinstance(app.focused, Input)
    await press_for(gcs, ("ctrl+e",), CommandKind.LAND_ALL)
    assert not isinstance(app.screen, ModalScreen)  # dialogs closed to show the status


async def test_emergency_key_with_a_confirmation_open(gcs: Ctx) -> None:
    app, pilot, swarm = gcs
    await pilot.press("t")
    assert isinstance(app.screen, ConfirmDialog)
    await press_for(gcs, ("f12",), CommandKind.LAND_ALL)
    assert not isinstance(app.screen, ModalScreen)
    await pilot.press("y")  # the takeoff confirmation is gone: 'y' does nothing
    await pilot.pause(0.2)
    assert all(CommandKind.TAKEOFF not in v.kinds() for v in swarm.all())


async def test_quit_never_lands(gcs: Ctx) -> None:
    app, pilot, swarm = gcs
    await pilot.press("q")
    assert isinstance(app.screen, ConfirmDialog)
    await pilot.press("y")
    await pilot.pause(0.3)
    assert app.return_code is not None or not app.is_running
    sent = [k for v in swarm.all() for k in v.kinds()]
    assert not {CommandKind.LAND, CommandKind.LAND_ALL} & set(sent)


async def test_gcs_heartbeats_reach_every_vehicle(gcs: Ctx) -> None:
    _, _, swarm = gcs
    await wait_until(lambda: all(len(v.heartbeats) >= 2 for v in swarm.all()), what="heartbeats")
    seqs = [hb.seq for hb in swarm[1].heartbeats]
    assert seqs == sorted(seqs) and not math.isnan(swarm[1].heartbeats[-1].time)
