"""Every GCS key produces the right command on the wire (Textual Pilot + real swarm link).

The vehicles are real swarm-link receivers on loopback (tests/gcs/linkswarm.py) that record the
commands they execute and ack them; the GCS app runs headless with its real link client.
"""

from __future__ import annotations

import math
from collections.abc import AsyncIterator
from typing import TypeVar

import numpy as np
import pytest
from textual.css.query import NoMatches
from textual.pilot import Pilot
from textual.screen import ModalScreen
from textual.widget import Widget
from textual.widgets import Input, OptionList, SelectionList

from cvpf import formation_offsets
from gcs.app import GcsApp
from gcs.dialogs import ConfirmDialog, GotoDialog
from gcs.widgets import LandAllPanel
from swarmlink import KILL_CONFIRM, Command, CommandKind
from tests.gcs.linkswarm import LinkSwarm, patient, swarm_config, wait_until

POSITIONS = {1: (0.0, 0.0), 2: (8.0, 0.0), 3: (16.0, 0.0)}

Ctx = tuple[GcsApp, Pilot[None], LinkSwarm]
T = TypeVar("T", bound=Widget)


@pytest.fixture
async def gcs(ports: object) -> AsyncIterator[Ctx]:
    cfg = swarm_config(ports)
    async with LinkSwarm(cfg) as swarm:
        app = GcsApp(cfg)
        patient(app)
        async with app.run_test(size=(120, 36)) as pilot:
            await wait_until(lambda: app.client is not None, what="GCS link open")
            swarm.airborne(POSITIONS)
            swarm.stream()
            await wait_until(lambda: all(app.model.state(v) for v in POSITIONS), what="states")
            yield app, pilot, swarm


def new_commands(swarm: LinkSwarm, before: dict[int, int], vid: int) -> list[Command]:
    return swarm[vid].commands[before[vid] :]


async def press_for(
    ctx: Ctx, keys: tuple[str, ...], kind: CommandKind, vids: tuple[int, ...] = (1, 2, 3)
) -> dict[int, Command]:
    """Press keys; wait until each of `vids` executed a command of `kind`; return them.

    A `y` is the answer to a confirmation: it is pressed once the question is on screen. The
    question often comes from a dialog's result callback (dialog closed -> question pushed),
    a step later than the key that closed the dialog, so a `y` pressed at once could land on
    the main screen and be lost."""
    app, pilot, swarm = ctx
    before = {v.vid: len(v.commands) for v in swarm.all()}
    for key in keys:
        if key == "y":
            await wait_until(
                lambda: isinstance(app.screen, ConfirmDialog),
                what=f"the confirmation before 'y' in {keys}",
            )
        await pilot.press(key)

    def got() -> bool:
        return all(any(c.kind is kind for c in new_commands(swarm, before, v)) for v in vids)

    log = app.screen_stack[0].query_one("#events").lines_text  # type: ignore[attr-defined]
    await wait_until(got, what=f"{kind.name} after {keys}; event log: {log[-5:]}")
    return {v: next(c for c in new_commands(swarm, before, v) if c.kind is kind) for v in vids}


async def sent_nothing(ctx: Ctx, kind: CommandKind) -> None:
    """No `kind` command reached any vehicle: a HOLD sent now arrives first. Commands leave in
    key order (each in its own worker, started in order) on loopback, so one sent before the
    HOLD would have been executed before it. A positive barrier, not a fixed sleep."""
    swarm = ctx[2]
    counts = {v.vid: v.kinds().count(kind) for v in swarm.all()}
    await press_for(ctx, ("h",), CommandKind.HOLD)
    assert {v.vid: v.kinds().count(kind) for v in swarm.all()} == counts == dict.fromkeys(counts, 0)


async def widget(app: GcsApp, selector: str, kind: type[T]) -> T:
    """The dialog's widget once it is mounted (a pushed screen composes asynchronously)."""
    found: list[T] = []

    def mounted() -> bool:
        try:
            found.append(app.screen.query_one(selector, kind))
        except NoMatches:
            return False
        return True

    await wait_until(mounted, what=f"{selector} mounted")
    return found[-1]


async def test_takeoff_needs_confirmation_and_goes_to_all(gcs: Ctx) -> None:
    app, pilot, _swarm = gcs
    await pilot.press("t")
    assert isinstance(app.screen, ConfirmDialog)
    await pilot.press("n")  # cancelled: nothing is sent
    await wait_until(lambda: not isinstance(app.screen, ModalScreen), what="question closed")
    await sent_nothing(gcs, CommandKind.TAKEOFF)
    cmds = await press_for(gcs, ("t", "y"), CommandKind.TAKEOFF)
    assert {c.altitude for c in cmds.values()} == {app.config.altitude}
    assert all(c.targets == () for c in cmds.values())
    # the ack travels back to the GCS after the vehicle executed the command
    await wait_until(lambda: "takeoff" in app.model.views()[0].last_ack, what="takeoff ack")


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
    cost = sum(
        float(np.sum((pos[i] - offs[cmd.slots[v]] - pos.mean(0)) ** 2))
        for i, v in enumerate((1, 2, 3))
    )
    import itertools

    best = min(
        sum(float(np.sum((pos[i] - offs[p[i]] - pos.mean(0)) ** 2)) for i in range(3))
        for p in itertools.permutations(range(3))
    )
    assert cost == pytest.approx(best)


async def test_next_formation_and_select_formation(gcs: Ctx) -> None:
    app, _, _ = gcs
    cmds = await press_for(gcs, ("f", "y"), CommandKind.SET_FORMATION)
    check_formation(cmds[1], "triangle", 8.0, 0.0)  # config starts with line -> next: triangle
    assert len({(c.cmd_id, tuple(c.slots.items())) for c in cmds.values()}) == 1  # one broadcast
    # shift+f: pick from the list (line, column, triangle, wedge, circle, ...): 'circle'
    _, pilot, _ = gcs
    await pilot.press("F")
    await wait_until(lambda: isinstance(app.focused, OptionList), what="the shape list focused")
    shapes = app.screen.shapes  # type: ignore[attr-defined]
    keys = ("down",) * (shapes.index("circle") - shapes.index("triangle")) + ("enter", "y")
    cmds = await press_for(gcs, keys, CommandKind.SET_FORMATION)
    check_formation(cmds[2], "circle", 8.0, 0.0)


async def test_goto_dialog_then_formation_keeps_goto_target(gcs: Ctx) -> None:
    app, pilot, _ = gcs
    await pilot.press("g")
    assert isinstance(app.screen, GotoDialog)
    for field, value in (("x", "40"), ("y", "-12.5"), ("speed", "2")):
        inp = await widget(app, f"#field-{field}", Input)
        inp.value = value
    await wait_until(lambda: app.focused is app.screen.query_one("#field-x"), what="x focused")
    cmds = await press_for(gcs, ("enter", "enter", "enter", "y"), CommandKind.GOTO)
    assert {(c.x, c.y, c.speed) for c in cmds.values()} == {(40.0, -12.5, 2.0)}
    # a formation change during a goto keeps the goto point as the target
    cmds2 = await press_for(gcs, ("f", "y"), CommandKind.SET_FORMATION)
    assert cmds2[1].target == (40.0, -12.5)


async def test_goto_dialog_rejects_bad_input(gcs: Ctx) -> None:
    app, pilot, _swarm = gcs
    await pilot.press("g")
    (await widget(app, "#field-x", Input)).value = "east"
    speed = await widget(app, "#field-speed", Input)
    speed.focus()
    await wait_until(lambda: app.focused is speed, what="speed focused")
    await pilot.press("enter")
    await wait_until(
        lambda: "not a number" in str(app.screen.query_one("#error").render()),
        what="the error shown",
    )
    assert isinstance(app.screen, GotoDialog)  # still open
    await pilot.press("escape")
    await wait_until(lambda: not isinstance(app.screen, ModalScreen), what="dialog closed")
    await sent_nothing(gcs, CommandKind.GOTO)


async def test_spacing_dialog(gcs: Ctx) -> None:
    app, pilot, _ = gcs
    await pilot.press("s")
    (await widget(app, "#field-spacing", Input)).value = "12"
    heading = await widget(app, "#field-heading_deg", Input)
    heading.value = "90"
    heading.focus()
    await wait_until(lambda: app.focused is heading, what="heading focused")
    cmds = await press_for(gcs, ("enter", "y"), CommandKind.SET_FORMATION)
    check_formation(cmds[3], "line", 12.0, 90.0)


async def test_params_editor_broadcasts_a_versioned_set(gcs: Ctx) -> None:
    app, pilot, _ = gcs
    await pilot.press("p")
    (await widget(app, "#p-v_limit", Input)).value = "2.5"
    (await widget(app, "#p-zoom", Input)).value = "0.5"  # >= v_limit / a_max
    cmds = await press_for(gcs, ("ctrl+s", "y"), CommandKind.SET_PARAMS)
    c = cmds[1]
    assert c.version == 1
    assert c.params["v_limit"] == 2.5 and c.params["zoom"] == 0.5
    assert c.params["k_velocity"] == app.config.cvpf.k_velocity
    # the next broadcast gets the next version
    await pilot.press("p")
    await widget(app, "#p-v_limit", Input)
    cmds = await press_for(gcs, ("ctrl+s", "y"), CommandKind.SET_PARAMS)
    assert cmds[2].version == 2


async def test_params_editor_refuses_invalid_values(gcs: Ctx) -> None:
    app, pilot, _swarm = gcs
    await pilot.press("p")
    (await widget(app, "#p-v_limit", Input)).value = "-1"
    await pilot.press("ctrl+s")
    await wait_until(
        lambda: "v_limit" in str(app.screen.query_one("#error").render()), what="the error shown"
    )
    await pilot.press("escape")
    await wait_until(lambda: not isinstance(app.screen, ModalScreen), what="editor closed")
    await sent_nothing(gcs, CommandKind.SET_PARAMS)


async def test_vehicle_selection_targets_later_commands(gcs: Ctx) -> None:
    app, pilot, swarm = gcs
    await pilot.press("v")
    await wait_until(lambda: isinstance(app.focused, SelectionList), what="the vehicle list")
    await pilot.press("down", "space", "enter")  # tick vehicle 2 only
    await wait_until(
        lambda: app.screen_stack[0].targets == (2,),  # type: ignore[attr-defined]
        what="commands to vehicle 2",
    )
    cmds = await press_for(gcs, ("h",), CommandKind.HOLD, vids=(2,))
    assert cmds[2].targets == (2,)
    await pilot.press("v")
    await wait_until(lambda: isinstance(app.focused, SelectionList), what="the vehicle list")
    await pilot.press("a")  # back to all
    await wait_until(
        lambda: app.screen_stack[0].targets == (),  # type: ignore[attr-defined]
        what="commands to all",
    )
    await press_for(gcs, ("h",), CommandKind.HOLD)
    # the HOLD to all is every vehicle's first, but vehicle 2's second: none went to 1 or 3 before
    assert [swarm[v].kinds().count(CommandKind.HOLD) for v in (1, 2, 3)] == [1, 2, 1]


async def test_kill_is_a_deliberate_two_step(gcs: Ctx) -> None:
    app, pilot, swarm = gcs
    await pilot.press("ctrl+k")
    word = await widget(app, "Input", Input)
    await wait_until(lambda: app.focused is word, what="the KILL field focused")
    await pilot.press(*"KIL", "enter")  # wrong word: stays open, nothing sent
    assert isinstance(app.screen, ModalScreen)
    word.value = ""
    cmds = await press_for(gcs, (*"KILL", "enter"), CommandKind.KILL)
    assert all(c.confirm == KILL_CONFIRM for c in cmds.values())
    # the wrong word sent nothing: the one KILL each vehicle got is the right word's
    assert all(v.kinds().count(CommandKind.KILL) == 1 for v in swarm.all())


async def test_rejection_reason_reaches_event_log_and_table(gcs: Ctx) -> None:
    app, _, swarm = gcs
    swarm[2].reject[CommandKind.TAKEOFF] = "not idle: formation"
    await press_for(gcs, ("t", "y"), CommandKind.TAKEOFF)
    log = app.screen.query_one("#events").lines_text  # type: ignore[attr-defined]
    await wait_until(
        lambda: any("rejected takeoff" in ln and "not idle" in ln for ln in log),
        what="rejection in the event log",
    )
    assert "not idle" in app.model.views()[1].last_ack


@pytest.mark.parametrize("key", ["ctrl+e", "f12"])
async def test_emergency_key_sends_land_all_without_confirmation(gcs: Ctx, key: str) -> None:
    app, _pilot, _ = gcs
    _, pilot, swarm = gcs
    await pilot.press(key)
    panel = app.screen.query_one(LandAllPanel)
    assert panel.has_class("-active") and panel.phase == "sending"  # lit by the key handler
    await wait_until(
        lambda: all(CommandKind.LAND_ALL in v.kinds() for v in swarm.all()),
        what="LAND_ALL at every vehicle",
    )
    cmds = [c for v in swarm.all() for c in v.commands if c.kind is CommandKind.LAND_ALL]
    assert all(c.targets == () for c in cmds)
    await wait_until(
        lambda: (
            app.model.land_all is not None
            and all(s is not None for s in app.model.land_all.values())
        ),
        what="land-all acks in the model",
    )
    await wait_until(lambda: "acked" in panel.text, what="acks on the panel")


async def test_emergency_key_with_an_input_focused(gcs: Ctx) -> None:
    """ctrl+e is also Input's 'cursor to end': the app-level priority binding must win."""
    app, pilot, _ = gcs
    await pilot.press("g")
    await wait_until(lambda: isinstance(app.focused, Input), what="an Input focused")
    await press_for(gcs, ("ctrl+e",), CommandKind.LAND_ALL)
    assert not isinstance(app.screen, ModalScreen)  # dialogs closed to show the status


async def test_emergency_key_with_a_confirmation_open(gcs: Ctx) -> None:
    app, pilot, _swarm = gcs
    await pilot.press("t")
    assert isinstance(app.screen, ConfirmDialog)
    await press_for(gcs, ("f12",), CommandKind.LAND_ALL)
    assert not isinstance(app.screen, ModalScreen)
    await pilot.press("y")  # the takeoff confirmation is gone: 'y' does nothing
    await sent_nothing(gcs, CommandKind.TAKEOFF)


async def test_quit_never_lands(gcs: Ctx) -> None:
    app, pilot, swarm = gcs
    await pilot.press("q")
    assert isinstance(app.screen, ConfirmDialog)
    log = app.screen_stack[0].query_one("#events").lines_text  # type: ignore[attr-defined]
    await pilot.press("y")
    await wait_until(lambda: app.return_code is not None or not app.is_running, what="exit")
    # the GCS logs every command before it leaves ("cmd ..."): none was a landing
    assert not [ln for ln in log if ln.startswith("cmd") and "land" in ln.lower()], log
    sent = [k for v in swarm.all() for k in v.kinds()]
    assert not {CommandKind.LAND, CommandKind.LAND_ALL} & set(sent)


async def test_gcs_heartbeats_reach_every_vehicle(gcs: Ctx) -> None:
    _, _, swarm = gcs
    await wait_until(lambda: all(len(v.heartbeats) >= 2 for v in swarm.all()), what="heartbeats")
    seqs = [hb.seq for hb in swarm[1].heartbeats]
    assert seqs == sorted(seqs) and not math.isnan(swarm[1].heartbeats[-1].time)
