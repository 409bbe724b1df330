"""`duss sitl`: run N simulated PX4 multirotors (or real PX4 SIH instances) until Ctrl-C."""

from __future__ import annotations

import argparse
import dataclasses
import math
import re
import signal
import sys
import threading
import time
from types import FrameType

from duss.errors import ConfigError
from duss.ports import PX4_PORTS
from sitl.estimator import FIX_AFTER_S
from sitl.world import DEFAULT_HOME, World, WorldConfig


def _floats(text: str, n_min: int, n_max: int, what: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise ConfigError(f"{what}: expected comma-separated numbers, got {text!r}") from None
    if not n_min <= len(vals) <= n_max or not all(math.isfinite(v) for v in vals):
        raise ConfigError(f"{what}: expected {n_min}..{n_max} finite numbers, got {text!r}")
    return vals


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="duss sitl",
        description=(
            "N simulated PX4 multirotors on the MAVLink wire, PX4 SITL port layout: vehicle i "
            "(system id i+1) binds API-LOCAL-BASE+i and sends to API-REMOTE-BASE+i (MAVSDK), and "
            "binds GCS-LOCAL-BASE+i and sends to GCS-PORT (QGroundControl)."
        ),
    )
    ap.add_argument("--count", type=int, default=1, help="number of vehicles (default 1)")
    ap.add_argument(
        "--layout",
        choices=("line", "grid"),
        default="line",
        help="spawn layout about --home: line east, or grid east/north",
    )
    ap.add_argument("--spacing", type=float, default=5.0, help="spawn spacing, m (default 5)")
    ap.add_argument(
        "--home",
        default=",".join(str(x) for x in DEFAULT_HOME),
        help="LAT,LON,ALT_AMSL of the swarm origin (vehicle 0's home)",
    )
    ap.add_argument(
        "--wind",
        default=None,
        help="SPEED,DIR_DEG[,GUST]: wind m/s blowing FROM DIR (deg), gust std m/s",
    )
    ap.add_argument(
        "--gps-noise",
        type=float,
        default=0.0,
        help="extra position noise sigma on top of the estimate, m (Gauss-Markov, 3 s correlation)",
    )
    ap.add_argument(
        "--ideal",
        action="store_true",
        help="no estimator error: report the true position and velocity (PX4 SITL "
        "reports EKF2's estimate, which wanders about the truth)",
    )
    ap.add_argument("--api-remote-base", type=int, default=PX4_PORTS.api_remote)
    ap.add_argument("--api-local-base", type=int, default=PX4_PORTS.api_local)
    ap.add_argument("--gcs-local-base", type=int, default=PX4_PORTS.gcs_local)
    ap.add_argument("--gcs-port", type=int, default=PX4_PORTS.gcs_remote)
    ap.add_argument(
        "--bind",
        default="127.0.0.1",
        help="address to bind (default loopback; 0.0.0.0 for a remote QGC)",
    )
    ap.add_argument(
        "--first-id",
        type=int,
        default=1,
        help="system id of the first vehicle (default 1): one swarm across several "
        "simulators; ports and spawn points follow the id (base + id - 1)",
    )
    ap.add_argument(
        "--api-remote-host",
        default="127.0.0.1",
        metavar="HOST[,HOST...]",
        help="where the API links send until a client latches (PX4 mavlink -t): "
        "one host, or one per vehicle (agents on their own machines)",
    )
    ap.add_argument(
        "--gcs-remote-host",
        default="127.0.0.1",
        metavar="HOST",
        help="where the GCS links send (the QGroundControl host)",
    )
    ap.add_argument(
        "--serial-api",
        nargs="?",
        const="pty",
        default=None,
        metavar="DEV[,DEV...]",
        help="API links on serial ports instead of UDP: a pseudo-terminal pair per "
        "vehicle (no value; the paths are printed) or one device per vehicle",
    )
    ap.add_argument(
        "--serial-baud",
        type=int,
        default=921600,
        help="baud rate of --serial-api (default 921600, TELEM2)",
    )
    ap.add_argument("--rate", type=float, default=100.0, help="physics/loop rate, Hz")
    ap.add_argument(
        "--rate-cap",
        type=float,
        default=None,
        help="cap every telemetry stream at this rate, Hz (default: PX4 rates)",
    )
    ap.add_argument(
        "--no-gps",
        default="",
        help="comma-separated vehicle indices (0-based) that never get a GPS fix",
    )
    ap.add_argument(
        "--boot-s",
        type=float,
        default=FIX_AFTER_S,
        help="seconds from start until the position estimate is valid",
    )
    ap.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="PX4 parameter default for every vehicle (repeatable)",
    )
    ap.add_argument("--no-gcs-link", action="store_true", help="do not open the GCS links")
    ap.add_argument(
        "--status-interval",
        type=float,
        default=5.0,
        help="seconds between status prints (0 = quiet)",
    )
    ap.add_argument("--duration", type=float, default=None, help="exit after this many s")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--px4",
        default=None,
        metavar="PATH",
        help="run real PX4 SITL SIH instances from this px4 binary instead",
    )
    ap.add_argument(
        "--work-dir",
        default=None,
        metavar="DIR",
        help="--px4: directory for the instances' files (etc copy, parameters, "
        "console logs, ULogs); default a new temporary directory, kept",
    )
    ap.add_argument(
        "--ready-timeout",
        type=float,
        default=60.0,
        help="--px4: seconds allowed until every instance has its links and a "
        "global position (default 60)",
    )
    return ap


def config_from_args(a: argparse.Namespace) -> WorldConfig:
    home = _floats(a.home, 3, 3, "--home")
    wind = (0.0, 0.0, 0.0)
    if a.wind:
        w = _floats(a.wind, 2, 3, "--wind")
        wind = (w[0], w[1], w[2] if len(w) > 2 else 0.0)
        if wind[0] < 0 or wind[2] < 0:
            raise ConfigError("--wind: speed and gust must be >= 0")
    if not (math.isfinite(a.gps_noise) and a.gps_noise >= 0):
        raise ConfigError("--gps-noise must be >= 0")
    params: dict[str, float] = {}
    for item in a.param:
        name, sep, value = item.partition("=")
        if not sep:
            raise ConfigError(f"--param expects NAME=VALUE, got {item!r}")
        try:
            params[name.strip()] = float(value)
        except ValueError:
            raise ConfigError(f"--param {name}: {value!r} is not a number") from None
    try:
        no_gps = tuple(int(x) for x in a.no_gps.split(",") if x.strip())
    except ValueError:
        raise ConfigError(f"--no-gps expects indices, got {a.no_gps!r}") from None
    return WorldConfig(
        count=a.count,
        layout=a.layout,
        spacing=a.spacing,
        home=(home[0], home[1], home[2]),
        api_remote_base=a.api_remote_base,
        api_local_base=a.api_local_base,
        gcs_local_base=a.gcs_local_base,
        gcs_port=a.gcs_port,
        bind=a.bind,
        rate_hz=a.rate,
        wind=wind,
        gps_noise=a.gps_noise,
        ideal=a.ideal,
        no_gps=no_gps,
        boot_s=a.boot_s,
        params=params,
        rate_cap_hz=a.rate_cap,
        gcs_link=not a.no_gcs_link,
        seed=a.seed,
        first_id=a.first_id,
        api_remote_hosts=tuple(h.strip() for h in a.api_remote_host.split(",")),
        gcs_remote_host=a.gcs_remote_host,
        serial_api=a.serial_api is not None,
        serial_devices=() if a.serial_api in (None, "pty") else tuple(a.serial_api.split(",")),
        serial_baud=a.serial_baud,
    )


# Options of the built-in simulator that real PX4 has no counterpart for, with their defaults.
_BUILTIN_ONLY = {
    "wind": None,
    "gps_noise": 0.0,
    "ideal": False,
    "rate": 100.0,
    "rate_cap": None,
    "no_gps": "",
    "boot_s": FIX_AFTER_S,
    "bind": "127.0.0.1",
    "first_id": 1,
    "api_remote_host": "127.0.0.1",
    "gcs_remote_host": "127.0.0.1",
    "serial_api": None,
    "serial_baud": 921600,
}


def _check_px4_options(a: argparse.Namespace) -> None:
    for name, default in _BUILTIN_ONLY.items():
        if getattr(a, name) != default:
            raise ConfigError(
                f"--{name.replace('_', '-')} is an option of the built-in "
                f"simulator; real PX4 (--px4) has no such setting"
            )
    if not (math.isfinite(a.ready_timeout) and a.ready_timeout > 0):
        raise ConfigError("--ready-timeout must be > 0")


_PX4_PARAM_NAME = re.compile(r"[A-Z][A-Z0-9_]{0,15}")


def validated_config(a: argparse.Namespace) -> WorldConfig:
    """The WorldConfig of parsed options, every check done (ConfigError), for either backend."""
    cfg = config_from_args(a)
    if a.px4:
        _check_px4_options(a)
        for name in cfg.params:  # real PX4 has parameters the built-in simulator does not model
            if not _PX4_PARAM_NAME.fullmatch(name):
                raise ConfigError(f"--param {name}: not a PX4 parameter name")
        dataclasses.replace(cfg, params={}).validate()
    else:
        if a.work_dir is not None:
            raise ConfigError("--work-dir is for --px4 (the built-in simulator writes no files)")
        cfg.validate()
    return cfg


def main(argv: list[str]) -> int:
    a = build_parser().parse_args(argv)
    cfg = validated_config(a)
    if a.px4:
        from sitl.px4 import run_px4

        return run_px4(
            a.px4,
            cfg,
            status_interval=a.status_interval,
            duration=a.duration,
            work_dir=a.work_dir,
            ready_timeout=a.ready_timeout,
        )
    world = World(cfg)
    stop = threading.Event()

    def _on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()
        world._stop.set()

    signal.signal(signal.SIGINT, _on_signal)
    signal.signal(signal.SIGTERM, _on_signal)
    f = cfg.first_index
    api = (
        f"serial {cfg.serial_baud} baud"
        if cfg.serial_api
        else f"udp {cfg.bind}:{cfg.api_local_base + f}+i -> "
        f"{','.join(cfg.api_remote_hosts)}:{cfg.api_remote_base + f}+i"
    )
    print(
        f"duss sitl: {cfg.count} vehicle(s), ids {cfg.first_id}..{cfg.first_id + cfg.count - 1};"
        f" API {api}; GCS udp {cfg.bind}:{cfg.gcs_local_base + f}+i -> "
        f"{cfg.gcs_remote_host}:{cfg.gcs_port}" + ("" if cfg.gcs_link else " (disabled)"),
        flush=True,
    )
    if cfg.serial_api:
        print("\n".join(world.api_link_lines()), flush=True)
    world.start()
    t0 = time.monotonic()
    try:
        while not stop.is_set():
            wait = a.status_interval if a.status_interval > 0 else 1.0
            if a.duration is not None:
                wait = min(wait, max(0.0, t0 + a.duration - time.monotonic()))
            stop.wait(wait)
            if a.duration is not None and time.monotonic() - t0 >= a.duration:
                break
            if not world.running and not stop.is_set():
                print("duss sitl: the simulation loop stopped unexpectedly", flush=True)
                return 1
            if a.status_interval > 0 and not stop.is_set():
                with world.lock:
                    lines = world.status_lines()
                print(
                    f"--- t={world.sim_time:7.1f}s rtf={world.real_time_factor:.3f} "
                    f"overruns={world.overruns} errors={world.errors}",
                    flush=True,
                )
                print("\n".join(lines), flush=True)
    finally:
        world.stop()
    print("duss sitl: stopped", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
