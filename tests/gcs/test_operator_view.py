"""What the operator sees, at the supported terminal sizes (issue 16): the land-all panel's
lifecycle, the emergency key at every width, the `last ack` column, the mode of a vehicle on
the ground, wrapped event lines, and the minimum size.

Each test drives the real app with Textual's Pilot and reads the screen as the terminal gets
it (tests/gcs/screen.py). The panel's lifecycle through a real land-all on the simulator, in a
real terminal, is tests/gcs/test_flight.py.
"""

from __future__ import annotations

import random
import time
from collections.abc import AsyncIterator, Callable

import pytest
from textual.pilot import Pilot

from gcs.app import GcsApp
from gcs.dialogs import ConfirmDialog
from gcs.model import SwarmModel
from gcs.widgets import EventLog, LandAllPanel
from gcs.widgets.event_log import LEVEL_W, STAMP_W
from gcs.widgets.key_bar import EMERGENCY_LABEL
from gcs.widgets.swarm_map import MapData, render_map
from gcs.widgets.swarm_table import ACK_MIN, plan_columns
from swarmconfig import sitl_swarm
from swarmlink import Ack, AckStatus, CommandKind, VehicleState
from tests.gcs.linkswarm import LinkSwarm, patient, swarm_config, wait_until
from tests.gcs.screen import screen_text
from tests.gcs.test_model import state

SIZES = [(80, 24), (100, 30), (200, 50)]
IDS = (1, 2, 3)
MAIN_KEYS = (
    "t takeoff",
    "l land",
    "h hold",
    "r return",
    "f next form",
    "F formation",
    "g goto",
    "s spacing",
    "p params",
    "v select",
    "^k KILL",
    "q quit",
)


class Clock:
    def __init__(self, t: float = 1000.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def offline(clock: Clock) -> GcsApp:
    return GcsApp(sitl_swarm(3, name="view"), clock=clock, connect=False)


def report(app: GcsApp, seq: int, **kw: object) -> None:
    """Every vehicle reports (8 m apart on a line), with the given fields."""
    for vid in IDS:
        app.model.update(state(vid, 8.0 * vid, 0.0, seq=seq, **kw))


async def until(
    pilot: Pilot[None], cond: Callable[[str], bool], what: str, timeout: float = 15.0
) -> str:
    """Repaint, let the app lay out and draw, read the screen; until `cond(screen text)` holds
    or `timeout` passes (then fail with `what` and the last screen)."""
    app = pilot.app
    end = time.monotonic() + timeout
    while True:
        app.screen_stack[0].repaint()  # type: ignore[attr-defined]
        await pilot.pause()
        text = screen_text(app)
        if cond(text):
            return text
        if time.monotonic() > end:
            raise AssertionError(f"screen never showed {what}; last screen:\n{text}")
        await pilot.pause(0.02)


def row(text: str, vid: int) -> str:
    """The table row of vehicle `vid` in a screen text."""
    return next(ln for ln in text.split("\n") if ln.split()[:1] == [str(vid)])


def has_row(text: str, vid: int) -> bool:
    return any(ln.split()[:1] == [str(vid)] for ln in text.split("\n"))


def bottom(text: str, n: int = 3) -> str:
    return "\n".join(text.split("\n")[-n:])


# --- 1. the land-all panel's lifecycle ----------------------------------------------------------


@pytest.mark.parametrize("size", SIZES)
async def test_land_all_panel_sending_landing_landed_then_dismissed(size: tuple[int, int]) -> None:
    clock = Clock()
    app = offline(clock)
    async with app.run_test(size=size) as pilot:
        report(app, 1, agent_state="formation", mode="OFFBOARD")
        await pilot.press("ctrl+e")
        panel = app.screen.query_one(LandAllPanel)
        await until(pilot, lambda s: "EMERGENCY LAND-ALL" in s and "1:..." in s, "the red panel")
        assert panel.phase == "sending"
        clock.t += 1.5
        report(app, 2, agent_state="emergency_land", mode="LAND")
        await until(pilot, lambda s: "ALL VEHICLES LANDING" in s and "1.5s" in s, "all landing")
        # `d` before every vehicle is down asks first; `n` keeps the panel
        await pilot.press("d")
        await wait_until(lambda: isinstance(app.screen, ConfirmDialog), what="hide question")
        await pilot.press("n")
        await wait_until(lambda: not isinstance(app.screen, ConfirmDialog), what="question gone")
        assert panel.phase == "landing"
        clock.t += 14.5
        report(app, 3, agent_state="landed", mode="OFFBOARD", in_air=False, armed=False)
        await until(
            pilot,
            lambda s: (
                "LAND-ALL DONE" in s
                and "all landed 16.0 s" in s
                and "1:down" in s
                and "d dismiss" in bottom(s)
            ),
            "the done panel and its dismiss key",
        )
        clock.t += 30.0  # the timer has stopped: the panel, repainted now, still says 16.0 s
        app.screen.repaint()  # type: ignore[attr-defined]
        assert panel.phase == "landed" and "all landed 16.0 s" in panel.text
        await pilot.press("d")  # done: dismissed without a question
        await until(
            pilot,
            lambda s: "LAND-ALL DONE" not in s and "d dismiss" not in bottom(s),
            "the panel and its key gone",
        )
        assert panel.phase == "" and not panel.display
        assert not isinstance(app.screen, ConfirmDialog)


@pytest.fixture(params=SIZES, ids=lambda s: f"{s[0]}x{s[1]}")
async def linked(
    request: pytest.FixtureRequest, ports: object
) -> AsyncIterator[tuple[GcsApp, Pilot[None], LinkSwarm]]:
    cfg = swarm_config(ports)
    async with LinkSwarm(cfg) as swarm:
        app = GcsApp(cfg)
        patient(app)
        async with app.run_test(size=request.param) as pilot:
            await wait_until(lambda: app.client is not None, what="GCS link open")
            swarm.airborne({vid: (8.0 * vid, 0.0) for vid in IDS}, agent_state="formation")
            swarm.stream()
            await wait_until(lambda: all(app.model.state(v) for v in IDS), what="states")
            yield app, pilot, swarm


async def test_takeoff_under_a_land_all_panel_names_it_and_dismisses_it(
    linked: tuple[GcsApp, Pilot[None], LinkSwarm],
) -> None:
    app, pilot, swarm = linked
    await pilot.press("f12")
    await wait_until(
        lambda: all(CommandKind.LAND_ALL in v.kinds() for v in swarm.all()),
        what="LAND_ALL at every vehicle",
    )
    swarm.airborne(
        {vid: (8.0 * vid, 0.0) for vid in IDS},
        agent_state="landed",
        mode="OFFBOARD",
        armed=False,
        in_air=False,
    )
    await until(pilot, lambda s: "LAND-ALL DONE" in s, "the done panel")
    await pilot.press("t")
    await wait_until(lambda: isinstance(app.screen, ConfirmDialog), what="takeoff question")
    dialog = app.screen
    assert isinstance(dialog, ConfirmDialog)
    assert "EMERGENCY LAND-ALL is still shown (done, all landed in" in dialog.detail
    assert "taking off dismisses it" in dialog.detail
    await pilot.press("y")
    await wait_until(
        lambda: all(CommandKind.TAKEOFF in v.kinds() for v in swarm.all()),
        what="TAKEOFF at every vehicle",
    )
    assert app.screen.query_one(LandAllPanel).phase == ""
    assert app.model.land_all is None


# --- 6. the panel lights on the key press, not on the next repaint ------------------------------


async def test_panel_lights_in_the_key_handler(
    linked: tuple[GcsApp, Pilot[None], LinkSwarm],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    app, pilot, swarm = linked
    main = app.screen_stack[0]
    # no repaint timer can light it: the main screen's own timer is stopped from here on
    for timer in list(main._timers):
        timer.stop()
    monkeypatch.setattr(main, "repaint", lambda: None)
    await pilot.press("ctrl+e")
    panel = app.screen.query_one(LandAllPanel)
    assert panel.phase == "sending" and panel.has_class("-active")  # no wait: it is already lit
    assert "EMERGENCY LAND-ALL" in panel.text
    await until(
        pilot,
        lambda s: "EMERGENCY LAND-ALL " in s.replace(EMERGENCY_LABEL, ""),
        "the panel on screen",
    )
    assert app.model.land_all is not None
    await wait_until(
        lambda: all(CommandKind.LAND_ALL in v.kinds() for v in swarm.all()),
        what="LAND_ALL at every vehicle",
    )


# --- 2. the emergency key at every supported width, and below the minimum -------------------------


@pytest.mark.parametrize("size", SIZES)
async def test_every_key_and_the_emergency_key_are_on_screen(size: tuple[int, int]) -> None:
    app = offline(Clock())
    async with app.run_test(size=size) as pilot:
        report(app, 1, agent_state="formation", mode="OFFBOARD")
        await until(
            pilot,
            lambda s: (
                all(k in bottom(s) for k in (EMERGENCY_LABEL, *MAIN_KEYS)) and "< 80x24" not in s
            ),
            "every key in the key bar, emergency first",
        )
        # every dialog keeps it visible (a tall dialog at 80x24 too)
        for key in ("t", "g", "p", "ctrl+k"):  # a question, the tall ones, one with an Input
            await pilot.press(key)
            await wait_until(lambda: len(app.screen_stack) == 2, what=f"dialog of {key!r}")
            await until(pilot, lambda s: EMERGENCY_LABEL in s, f"the emergency key over {key!r}")
            await pilot.press("escape")
            await wait_until(lambda: len(app.screen_stack) == 1, what=f"{key!r} dialog closed")


async def test_below_the_minimum_size_the_screen_says_so_and_keeps_the_emergency_key() -> None:
    app = offline(Clock())
    async with app.run_test(size=(60, 20)) as pilot:
        report(app, 1, agent_state="formation", mode="OFFBOARD")
        await until(
            pilot,
            lambda s: (
                "terminal 60x20 < 80x24" in s
                and EMERGENCY_LABEL in s
                and "─ map " not in s
                and "─ events " not in s
                and has_row(s, 1)
            ),
            "the too-small notice, the table and the emergency key",
        )
        await pilot.press("ctrl+e")
        await until(
            pilot,
            lambda s: "EMERGENCY LAND-ALL " in s.replace(EMERGENCY_LABEL, ""),
            "the land-all panel",
        )
        await pilot.resize_terminal(100, 30)
        await until(pilot, lambda s: "< 80x24" not in s and "─ map " in s, "the full screen back")


# --- 3. the last-ack column fits --------------------------------------------------------------


@pytest.mark.parametrize("size", SIZES)
async def test_last_ack_is_whole_at_every_size(size: tuple[int, int]) -> None:
    app = offline(Clock())
    async with app.run_test(size=size) as pilot:
        report(app, 1, agent_state="formation", mode="OFFBOARD")
        label, short = "formation triangle 8 m 0 deg", "triangle 8m 0°"
        for vid in (1, 2):
            app.model.record_ack(Ack(7, vid, AckStatus.ACCEPTED), label, short)
        reason = "not in formation: state hovering since the last takeoff"
        app.model.record_ack(
            Ack(8, 3, AckStatus.REJECTED, reason), "goto 40,30 at 2 m/s", "goto 40,30"
        )
        full, compact = f"{label} accepted", f"{short} ok"
        rejected = f"goto 40,30 at 2 m/s rejected: {reason}"
        wide = size[0] >= 200

        def whole(s: str) -> bool:
            if not all(has_row(s, v) for v in IDS):
                return False
            one, two, three = (row(s, v) for v in IDS)
            if wide:  # the column takes the room: everything in full
                return full in one and full in two and rejected in three
            return (
                all(full in r or compact in r for r in (one, two))
                and "goto 40,30" in three
                and ("REJ" in three or "rejected" in three)
            )

        await until(pilot, whole, f"every ack whole at {size}")


def test_plan_columns_drops_the_least_needed_and_gives_ack_the_rest() -> None:
    widths = {
        "id": 2,
        "link": 9,
        "state": 14,
        "mode": 8,
        "arm": 3,
        "air": 3,
        "batt": 4,
        "alt": 5,
        "pos": 13,
        "speed": 3,
        "nbrs": 5,
        "slot": 4,
        "err": 5,
        "ack": 8,
    }
    order, ack = plan_columns(widths, 200)
    assert len(order) == 14 and ack == 200 - sum(w + 2 for k, w in widths.items() if k != "ack") - 2
    order, ack = plan_columns(widths, 80)
    assert order[:5] == ("id", "link", "state", "mode", "arm") and "nbrs" not in order
    assert ack >= ACK_MIN and sum(widths[k] + 2 for k in order if k != "ack") + ack + 2 <= 80


# --- 4. the mode of a disarmed vehicle on the ground ---------------------------------------------


@pytest.mark.parametrize("size", SIZES)
async def test_disarmed_on_the_ground_reads_disarmed_with_the_raw_mode(
    size: tuple[int, int],
) -> None:
    app = offline(Clock())
    async with app.run_test(size=size) as pilot:
        app.model.update(
            state(1, 0.0, 0.0, agent_state="landed", mode="OFFBOARD", armed=False, in_air=False)
        )
        app.model.update(state(2, 8.0, 0.0, agent_state="formation", mode="OFFBOARD"))
        app.model.update(state(3, 16.0, 0.0, agent_state="landing", mode="LAND", in_air=False))

        def shown(s: str) -> bool:
            if not all(has_row(s, v) for v in IDS):
                return False
            one, two, three = (row(s, v) for v in IDS)
            return (
                "disarmed (OFFBOARD)" in one
                and "OFFBOARD" in two
                and "disarmed" not in two
                and "LAND" in three
                and "disarmed" not in three
            )  # armed on the ground

        await until(pilot, shown, "disarmed (OFFBOARD) for vehicle 1 only")


# --- 5. wrapped event lines are indented ---------------------------------------------------------


@pytest.mark.parametrize("size", SIZES)
async def test_wrapped_event_lines_start_under_the_message(size: tuple[int, int]) -> None:
    app = offline(Clock())
    async with app.run_test(size=size) as pilot:
        log = app.screen.query_one(EventLog)
        words = " ".join(f"word{i}" for i in range(60))
        app.log_event("reject", f"vehicle 3 rejected goto: {words}")
        await wait_until(lambda: any("word59" in s.text for s in log.lines), what="the entry")
        await pilot.pause()
        texts = [s.text for s in log.lines]
        first = next(i for i, t in enumerate(texts) if t.split()[:2] == ["0.0s", "reject"])
        last = next(i for i, t in enumerate(texts) if "word59" in t)
        assert last > first, f"the entry did not wrap at {size}: {texts}"
        indent = STAMP_W + LEVEL_W  # where the message column starts
        assert texts[first][indent:].startswith("vehicle"), texts
        for t in texts[first + 1 : last + 1]:
            assert t[:indent].strip() == "" and t[indent] != " ", texts


@pytest.mark.parametrize("size", SIZES)
async def test_newest_event_stays_in_view_when_the_land_all_panel_opens(
    size: tuple[int, int],
) -> None:
    """The panel takes rows from the event log; the log must stay on its newest line (before
    the fix it kept its old offset, and the latest events sat below the fold)."""
    app = offline(Clock())
    async with app.run_test(size=size):
        log = app.screen.query_one(EventLog)
        for k in range(40):
            app.log_event("ack", f"vehicle {k % 3 + 1} accepted event {k}")
        await wait_until(lambda: len(log.lines) >= 40 and log.is_vertical_scroll_end, what="log")
        assert log.max_scroll_y > 0, "the log must overflow for this test to mean anything"
        height = log.scrollable_content_region.height
        app.model.start_land_all(now=1000.0)
        app.screen.repaint()  # type: ignore[attr-defined]
        panel = app.screen.query_one(LandAllPanel)
        await wait_until(lambda: panel.has_class("-active"), what="the land-all panel")
        await wait_until(
            lambda: log.scrollable_content_region.height < height, what="the log to shrink"
        )
        await wait_until(lambda: log.is_vertical_scroll_end, what="the newest line in view")


# --- issue 13: the map's rows are stable ----------------------------------------------------------


def test_map_puts_vehicles_at_the_same_y_on_one_row_whatever_the_noise() -> None:
    """Three vehicles at y = 0.0 (a line east-west), a few cm of GPS noise each, many draws and
    map sizes: each vehicle's glyph is on the same row as the others every time."""
    rng = random.Random(13)
    for trial in range(400):
        width, height = rng.choice([(40, 16), (60, 20), (61, 23), (98, 27), (128, 41)])
        x0 = rng.uniform(-30, 30)
        views = []
        for vid in IDS:
            y = rng.uniform(-0.05, 0.05)
            s = VehicleState(
                vid, 0.0, (x0 + 8.0 * vid, y, 10.0), (0.0, 0.0, 0.0), seq=1, in_air=True, armed=True
            )
            model = SwarmModel([vid], clock=lambda: 0.0)
            model.update(s, now=0.0)
            views.append(model.views(0.0)[0])
        text = render_map(MapData(tuple(views), (), None), width, height).plain.split("\n")
        drawn = text[1 : height - 1]  # between the header and the scale bar
        rows = {g: [r for r, line in enumerate(drawn) if g in line] for g in "123"}
        assert all(len(r) == 1 for r in rows.values()), (trial, rows, "\n".join(text))
        assert len({r[0] for r in rows.values()}) == 1, (trial, width, height, "\n".join(text))
