"""`duss gcs --config CFG` (the TUI) and `duss mission run MISSION.yaml --config CFG` (headless).

The mission runner prints a progress bar with the current step on a TTY and one plain line per
step otherwise (CI logs); it exits 0 only if every step succeeded with every vehicle. When the
mission ends (done or failed) it keeps the swarm link and its GCS heartbeats up for as long as a
vehicle still reports being armed or in the air, so that no vehicle falls into its GCS-loss
failsafe because the runner quit. Ctrl-C, SIGTERM and SIGHUP (the operator's terminal or SSH
session gone: nobody can intervene any more) send EMERGENCY LAND-ALL and wait for the acks
before exiting (128 + the signal: 130, 143, 129). The progress goes to stdout, which may be gone
by then: a write that fails stops the progress, never the mission or its LAND-ALL.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import signal
import sys
import time
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO, TypeVar

from duss.errors import ConfigError
from duss.streams import Output, TolerantOutput
from duss.tasks import cancel_until_done
from gcs.mission_file import MissionSpec, load_mission
from swarmconfig import SwarmConfig, load_swarm

if TYPE_CHECKING:  # the runner's modules load only when a mission flies
    from gcs.mission import MissionResult

T = TypeVar("T")

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_SIGNAL_BASE = 128  # + the signal that stopped the mission: 130 Ctrl-C, 143 TERM, 129 HUP

#: What stops a mission with EMERGENCY LAND-ALL.
LAND_ALL_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


def _tui_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="duss gcs", description="the Textual ground control station")
    p.add_argument("--config", required=True, help="swarm config YAML (configs/sitl-3.yaml)")
    p.add_argument(
        "--offline",
        action="store_true",
        help="do not open the swarm link (look at the screen only)",
    )
    p.add_argument("--mission", help="fly this mission file from the TUI (keys stay live)")
    p.add_argument("--run-dir", help="with --mission: write events.csv here")
    p.add_argument(
        "--epoch",
        type=float,
        default=None,
        help="flight epoch (unix time) shared with the agents' logs",
    )
    return p


def main_tui(argv: list[str]) -> int:
    """Run the TUI; with --mission the exit code is the mission's (0 ok, 1 failed/stopped)."""
    args = _tui_parser().parse_args(argv)
    cfg = load_swarm(args.config)
    spec = load_mission(args.mission) if args.mission else None
    if spec is not None and args.offline:
        raise ConfigError("--mission needs the swarm link: drop --offline")
    from gcs.app import GcsApp  # Textual only when the TUI is wanted

    app = GcsApp(
        cfg,
        connect=not args.offline,
        mission=spec,
        run_dir=Path(args.run_dir) if args.run_dir else None,
        epoch=args.epoch,
    )
    app.run()
    if spec is None:
        return EXIT_OK
    return EXIT_OK if app.mission_result is not None and app.mission_result.ok else EXIT_FAILED


# --- headless mission runner -------------------------------------------------------------------
class ProgressPrinter:
    """Progress bar + current step on a TTY, one line per step event otherwise."""

    BAR = 24

    def __init__(self, out: Output, tty: bool | None = None) -> None:
        self.out = out
        self.tty = out.isatty() if tty is None else tty
        self._last_tick = 0.0
        self._line_len = 0

    def _bar(self, done: int, total: int) -> str:
        filled = round(self.BAR * done / max(1, total))
        return "[" + "#" * filled + "-" * (self.BAR - filled) + f"] {done}/{total}"

    def __call__(self, p: object) -> None:
        from gcs.mission import Progress

        assert isinstance(p, Progress)
        label = "" if p.index < 0 else f"step {p.index + 1}/{p.total} "
        done = max(0, p.index + (1 if p.kind == "ok" else 0))
        if p.kind == "lost":
            self.line(f"{label}{p.step}: {p.detail}")
            return
        if self.tty:
            if p.kind == "tick" and time.monotonic() - self._last_tick < 0.25:
                return
            self._last_tick = time.monotonic()
            if p.kind in ("ok", "fail"):
                mark = "ok" if p.kind == "ok" else "FAILED"
                self._clear()
                print(
                    f"{label}{p.step}: {mark} ({p.elapsed_s:.1f} s)"
                    + (f": {p.detail}" if p.detail else ""),
                    file=self.out,
                )
            line = f"{self._bar(done, p.total)}  {label}{p.step}  {p.elapsed_s:5.1f}s  {p.detail}"
            self._clear()
            self.out.write(line[:160])
            self._line_len = len(line[:160])
            self.out.flush()
        else:
            if p.kind == "tick":
                return
            if p.kind == "start":
                print(f"{label}{p.step} ...", file=self.out, flush=True)
            else:
                mark = "ok" if p.kind == "ok" else "FAILED"
                print(
                    f"{label}{p.step}: {mark} ({p.elapsed_s:.1f} s)"
                    + (f": {p.detail}" if p.detail else "")
                    + f"  {self._bar(done, p.total)}",
                    file=self.out,
                    flush=True,
                )

    def line(self, text: str) -> None:
        """One line of its own (the progress bar, if any, is redrawn by the next tick)."""
        self._clear()
        print(text, file=self.out, flush=True)

    def _clear(self) -> None:
        if self._line_len:
            self.out.write("\r" + " " * self._line_len + "\r")
            self._line_len = 0

    def finish(self) -> None:
        if self.tty:
            self._clear()
            self.out.flush()


def _mission_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="duss mission", description="run a mission file headless")
    sub = p.add_subparsers(dest="action", required=True)
    run = sub.add_parser("run", help="fly MISSION.yaml on the swarm of --config")
    run.add_argument("mission", help="mission file (configs/missions/paper.yaml)")
    run.add_argument("--config", required=True, help="swarm config YAML")
    run.add_argument("--run-dir", help="write events.csv (formation changes, commands) here")
    run.add_argument(
        "--epoch",
        type=float,
        default=None,
        help="flight epoch (unix time) shared with the agents' logs",
    )
    run.add_argument(
        "--connect-timeout",
        type=float,
        default=30.0,
        help="seconds to wait for every vehicle to report (default 30)",
    )
    check = sub.add_parser("check", help="validate a mission file and print its steps")
    check.add_argument("mission")
    return p


async def run_mission(
    spec: MissionSpec,
    cfg: SwarmConfig,
    *,
    run_dir: Path | None = None,
    epoch: float | None = None,
    connect_timeout_s: float = 30.0,
    out: TextIO = sys.stdout,
) -> int:
    """Fly `spec`; Ctrl-C, SIGTERM or SIGHUP cancels the mission and sends LAND-ALL."""
    from gcs.mission import Mission

    text = TolerantOutput(out)
    printer = ProgressPrinter(text)
    loop = asyncio.get_running_loop()
    async with Mission.connect(cfg, run_dir=run_dir, epoch=epoch) as mission:

        async def fly() -> MissionResult:
            result = await mission.run(spec, printer, connect_timeout_s)
            printer.finish()
            print(_result_line(spec, result), file=text, flush=True)

            def flying(ids: tuple[int, ...]) -> None:
                printer.line(
                    f"vehicle(s) {', '.join(map(str, ids))} still armed or in the air: "
                    "keeping the swarm link up until they are on the ground "
                    "(Ctrl-C: EMERGENCY LAND-ALL)"
                )

            await mission.keep_link_while_flying(flying)
            return result

        task = asyncio.create_task(fly())
        interrupted: asyncio.Future[int] = loop.create_future()  # the signal that stopped it

        def on_signal(sig: int) -> None:
            if not interrupted.done():
                mission.stop()
                interrupted.set_result(sig)

        for sig in LAND_ALL_SIGNALS:
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.add_signal_handler(sig, on_signal, sig)
        try:
            landing = await interruptible(task, interrupted, mission.land_all)
            if landing is None:
                result = task.result()
            else:
                printer.finish()
                print("\ninterrupted: sending EMERGENCY LAND-ALL ...", file=text, flush=True)
                acks = await landing
                for vid in cfg.vehicle_ids:
                    a = acks.get(vid)
                    lost = " (lost)" if vid in mission.lost else ""
                    print(f"  vehicle {vid}: {a.status.value if a else 'NO ACK'}{lost}", file=text)
                missing = [v for v in cfg.vehicle_ids if v not in acks]
                print(
                    "land-all acked by every vehicle"
                    if not missing
                    else f"land-all NOT acked by {missing}",
                    file=text,
                    flush=True,
                )
                return EXIT_SIGNAL_BASE + interrupted.result()
        finally:
            for sig in LAND_ALL_SIGNALS:
                with contextlib.suppress(NotImplementedError, RuntimeError):
                    loop.remove_signal_handler(sig)
        return EXIT_OK if result.ok else EXIT_FAILED


async def interruptible(
    task: asyncio.Task[Any],
    interrupt: asyncio.Future[Any],
    land_all: Callable[[], Awaitable[T]],
) -> asyncio.Future[T] | None:
    """Wait for `task` or `interrupt` (done: interrupted), whichever comes first; None if the
    task ended first.

    On an interrupt LAND-ALL goes out at once (the returned future: its acks), and only then is
    the task stopped, cancelled again until it ends (duss.tasks): a mission step waiting on
    acks can swallow one cancel."""
    await asyncio.wait({task, interrupt}, return_when=asyncio.FIRST_COMPLETED)
    if not interrupt.done():
        return None
    landing = asyncio.ensure_future(land_all())
    await cancel_until_done([task])
    return landing


def _result_line(spec: MissionSpec, result: MissionResult) -> str:
    if result.ok:
        total = sum(o.duration_s for o in result.outcomes)
        return f"mission {spec.name}: OK, {len(result.outcomes)} steps in {total:.0f} s"
    failed = result.failed_step
    if failed is None:  # every step done, but without some vehicles
        return (
            f"mission {spec.name}: INCOMPLETE, {result.reason} "
            f"(on_vehicle_lost: {spec.on_vehicle_lost})"
        )
    where = f"step {failed.index + 1} {failed.step}" if failed.index >= 0 else "connect"
    sent = result.followup or "nothing sent: nothing took off"
    return f"mission {spec.name}: FAILED at {where}: {result.reason} ({sent})"


def main_mission(argv: list[str]) -> int:
    args = _mission_parser().parse_args(argv)
    spec = load_mission(args.mission)
    if args.action == "check":
        from gcs.mission_file import describe

        print(
            f"mission {spec.name}: {len(spec.steps)} steps, on_failure {spec.on_failure}, "
            f"on_vehicle_lost {spec.on_vehicle_lost}, at most {spec.total_timeout_s:.0f} s"
        )
        for i, s in enumerate(spec.steps):
            print(f"  {i + 1:2d}. {describe(s)}")
        return EXIT_OK
    cfg = load_swarm(args.config)
    if args.connect_timeout <= 0:
        raise ConfigError("--connect-timeout: must be > 0")
    run_dir = Path(args.run_dir) if args.run_dir else None
    return asyncio.run(
        run_mission(
            spec, cfg, run_dir=run_dir, epoch=args.epoch, connect_timeout_s=args.connect_timeout
        )
    )
