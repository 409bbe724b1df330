"""`duss sitl --px4 PATH`: real PX4 SITL SIH quadrotors behind the simulator's port layout.

Design (docs/sitl.md, "Real PX4"):
- Work dir. Nothing is written into the PX4 build (it may be read-only and is shared). The run's
  work dir (`--work-dir`, by default a new temporary dir) holds `etc/`, a patched copy of the
  build's start-up scripts, `bin/`, the `px4-<module>` client links PX4's scripts call (a copied
  build may have lost them), and one `vehicle-<sysid>/` per vehicle: its working directory,
  where PX4 keeps parameters, dataman, its console output (`out.log`) and its ULog files
  (`log/<date>/<time>.ulg`), and `clock.csv`: (unix time, PX4 boot time) pairs sampled every
  5 s, which place the ULog on the agents' clock (SIH logs no GPS UTC time).
- Links. The copy's `px4-rc.mavlink` opens exactly the links the layout asks for, from
  environment variables: API `api_local+i -> api_remote+i` (onboard mode, as PX4's API link) and,
  unless `--no-gcs-link`, GCS `gcs_local+i -> gcs_port` with PX4's GCS stream rates. PX4's
  default links (GCS 18570+i, API 14580+i, payload, gimbal, SIH display) are never opened, so a
  build's six MAVLink instances suffice and no other run's ports are touched.
- Instances. PX4 keys its daemon socket (/tmp/px4-sock-N) and lock on the *instance number* N.
  Vehicle i runs as instance N = api_local+i: the run owns that UDP port, so two runs on disjoint
  port blocks always use disjoint instance numbers. The copy's rcS takes MAV_SYS_ID from the
  environment, so vehicle i keeps system id i+1 whatever N is.
- Parameters before boot. SIH_LOC_LAT0/LON0/H0 (each vehicle's home, from the layout) and every
  `--param` go in as PX4_PARAM_<NAME> environment variables, which rcS applies before the
  simulator and the estimator start: the EKF origin is the vehicle's home from the first sample.
- Readiness. A probe on PX4's UDP links would take them over (PX4 locks a link onto the first
  peer that sends to it) and the API link's client port belongs to the agent, so readiness is read
  from PX4 itself: its console confirms each link with its exact ports (a MAVLink link sends
  HEARTBEAT from its start), `home set` says the commander has a valid global position and home,
  and the `listener home_position` client command reads that home back. A deadline
  (`--ready-timeout`) bounds the wait. A refused link or an instance that dies is a clear error
  and exit code 1, as for the built-in simulator's failures.
- Shutdown. PX4 processes stay in this process's process group (a ProcessGroup that stops us also
  reaches them) and die with us (PR_SET_PDEATHSIG); SIGINT/SIGTERM stop every instance (SIGINT,
  then SIGKILL after a grace period) and each is reaped.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import IO

import numpy as np
import pymap3d

from duss.errors import ConfigError, DussError
from sitl.world import WorldConfig, layout_positions

SIH_QUADX_AIRFRAME = "10040"
READY_TIMEOUT_S = 60.0
STOP_GRACE_S = 5.0
_RCS_SYSID = "param set MAV_SYS_ID $((px4_instance+1))"
_RCS_SYSID_ENV = "param set MAV_SYS_ID ${DUSS_MAV_SYS_ID:-$((px4_instance+1))}"
# PX4's GCS link streams (its stock px4-rc.mavlink), kept for a GCS on our GCS link.
_GCS_STREAMS = (
    ("POSITION_TARGET_LOCAL_NED", 50),
    ("LOCAL_POSITION_NED", 50),
    ("GLOBAL_POSITION_INT", 50),
    ("ATTITUDE", 50),
    ("ATTITUDE_QUATERNION", 50),
    ("ATTITUDE_TARGET", 50),
    ("SERVO_OUTPUT_RAW_0", 50),
    ("RC_CHANNELS", 20),
)
_LINK_RE = re.compile(
    r"\[mavlink\] mode: (\w+), data rate: \d+ B/s on udp port (\d+) "
    r"remote port (\d+)"
)
_LINK_FAILED_RE = re.compile(r"DUSS-LINK-FAILED (\w+) (\d+) (\d+)")
NAV_STATES = {
    0: "MANUAL",
    1: "ALTCTL",
    2: "POSCTL",
    3: "AUTO_MISSION",
    4: "AUTO_LOITER",
    5: "AUTO_RTL",
    10: "ACRO",
    12: "DESCEND",
    13: "TERMINATION",
    14: "OFFBOARD",
    15: "STAB",
    17: "AUTO_TAKEOFF",
    18: "AUTO_LAND",
    19: "AUTO_FOLLOW",
    20: "AUTO_PRECLAND",
    21: "ORBIT",
}


@dataclass(frozen=True)
class Px4Build:
    """A PX4 SITL build: the px4 binary and the ROMFS (etc/) next to its bin/."""

    binary: Path
    etc: Path

    @classmethod
    def locate(cls, px4_bin: str | Path) -> Px4Build:
        binary = Path(px4_bin).expanduser().resolve()
        if not binary.is_file() or not os.access(binary, os.X_OK):
            raise ConfigError(f"--px4: {px4_bin} is not an executable PX4 binary")
        etc = binary.parent.parent / "etc"
        for need in (
            "init.d-posix/rcS",
            "init.d-posix/px4-rc.mavlink",
            f"init.d-posix/airframes/{SIH_QUADX_AIRFRAME}_sihsim_quadx",
        ):
            if not (etc / need).is_file():
                raise ConfigError(
                    f"--px4: {etc / need} not found: {px4_bin} is not the bin/px4 "
                    f"of a PX4 SITL build (px4_sitl_default)"
                )
        return cls(binary, etc)


@dataclass(frozen=True)
class Px4Vehicle:
    """Where and how vehicle `index` runs: its PX4 instance number, ports and home."""

    index: int
    sysid: int
    instance: int
    api_local: int
    api_remote: int
    gcs_local: int | None
    gcs_remote: int
    home: tuple[float, float, float]
    cwd: Path

    def links(self) -> dict[str, tuple[int, int]]:
        """The links PX4 must confirm: name -> (local port, remote port)."""
        out = {"api": (self.api_local, self.api_remote)}
        if self.gcs_local is not None:
            out["gcs"] = (self.gcs_local, self.gcs_remote)
        return out


def plan_vehicles(cfg: WorldConfig, work_dir: Path) -> list[Px4Vehicle]:
    enu = layout_positions(cfg.count, cfg.layout, cfg.spacing)
    lat, lon, alt = pymap3d.enu2geodetic(enu[:, 0], enu[:, 1], np.zeros(cfg.count), *cfg.home)
    return [
        Px4Vehicle(
            index=i,
            sysid=i + 1,
            instance=cfg.api_local_base + i,
            api_local=cfg.api_local_base + i,
            api_remote=cfg.api_remote_base + i,
            gcs_local=cfg.gcs_local_base + i if cfg.gcs_link else None,
            gcs_remote=cfg.gcs_port,
            home=(float(lat[i]), float(lon[i]), float(alt[i])),
            cwd=work_dir / f"vehicle-{i + 1}",
        )
        for i in range(cfg.count)
    ]


def _mavlink_rc() -> str:
    gcs_streams = "\n".join(
        f"\tmavlink stream -r {hz} -s {name} -u $DUSS_MAV_GCS_LOCAL" for name, hz in _GCS_STREAMS
    )
    return f"""#!/bin/sh
# Written by `duss sitl --px4`: exactly the links of the run's port layout, none of PX4's defaults.
if ! mavlink start -x -u $DUSS_MAV_API_LOCAL -r 4000000 -f -m onboard -o $DUSS_MAV_API_REMOTE
then
	echo "DUSS-LINK-FAILED api $DUSS_MAV_API_LOCAL $DUSS_MAV_API_REMOTE"
fi
if [ -n "$DUSS_MAV_GCS_LOCAL" ]; then
	if mavlink start -x -u $DUSS_MAV_GCS_LOCAL -r 4000000 -f -o $DUSS_MAV_GCS_REMOTE
	then
{gcs_streams}
	else
		echo "DUSS-LINK-FAILED gcs $DUSS_MAV_GCS_LOCAL $DUSS_MAV_GCS_REMOTE"
	fi
fi
"""


def prepare_work_dir(build: Px4Build, work_dir: Path) -> Path:
    """Copy and patch etc/ and make the client links; returns the bin dir to put on PATH."""
    etc = work_dir / "etc"
    if etc.exists():
        shutil.rmtree(etc)
    shutil.copytree(build.etc, etc, symlinks=True)
    for p in (etc, *etc.rglob("*")):
        if not p.is_symlink():
            p.chmod(p.stat().st_mode | 0o200)  # the build's files may be read-only
    rcs = etc / "init.d-posix" / "rcS"
    text = rcs.read_text()
    if _RCS_SYSID not in text:
        raise ConfigError(
            f"--px4: {build.etc}/init.d-posix/rcS has no `{_RCS_SYSID}` line: "
            f"unsupported PX4 version (v1.16 expected)"
        )
    rcs.write_text(text.replace(_RCS_SYSID, _RCS_SYSID_ENV))
    (etc / "init.d-posix" / "px4-rc.mavlink").write_text(_mavlink_rc())
    bin_dir = work_dir / "bin"
    bin_dir.mkdir(parents=True, exist_ok=True)
    alias = (
        (build.binary.parent / "px4-alias.sh").read_text(errors="replace")
        if (build.binary.parent / "px4-alias.sh").is_file()
        else ""
    )
    modules = set(re.findall(r"px4-(\w+)", alias)) | {"param", "listener", "mavlink", "shutdown"}
    modules |= {p.name[4:] for p in build.binary.parent.glob("px4-*") if "." not in p.name}
    for m in sorted(modules):
        link = bin_dir / f"px4-{m}"
        if link.is_symlink() or link.exists():
            link.unlink()
        link.symlink_to(build.binary)
    return bin_dir


def _param_text(v: float) -> str:
    return str(int(v)) if float(v).is_integer() else repr(float(v))


def vehicle_env(v: Px4Vehicle, params: dict[str, float], bin_dir: Path) -> dict[str, str]:
    env = dict(os.environ)
    env.update(
        PATH=f"{bin_dir}:{env.get('PATH', '/usr/bin:/bin')}",
        PX4_SYS_AUTOSTART=SIH_QUADX_AIRFRAME,
        PX4_SIM_MODEL="sihsim_quadx",
        PX4_SIMULATOR="sihsim",
        DUSS_MAV_SYS_ID=str(v.sysid),
        DUSS_MAV_API_LOCAL=str(v.api_local),
        DUSS_MAV_API_REMOTE=str(v.api_remote),
        DUSS_MAV_GCS_REMOTE=str(v.gcs_remote),
    )
    env.pop("DUSS_MAV_GCS_LOCAL", None)
    if v.gcs_local is not None:
        env["DUSS_MAV_GCS_LOCAL"] = str(v.gcs_local)
    for k, val in params.items():
        env[f"PX4_PARAM_{k}"] = _param_text(val)
    lat, lon, alt = v.home
    env.update(
        PX4_PARAM_SIH_LOC_LAT0=f"{lat:.8f}",
        PX4_PARAM_SIH_LOC_LON0=f"{lon:.8f}",
        PX4_PARAM_SIH_LOC_H0=f"{alt:.2f}",
    )
    return env


def _die_with_parent() -> None:
    """In the child: SIGKILL it when the process that started it dies (Linux)."""
    with contextlib.suppress(Exception):
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


@dataclass
class Px4Instance:
    """One running PX4 process and what its console has said so far."""

    vehicle: Px4Vehicle
    popen: subprocess.Popen[bytes]
    log_path: Path
    links: dict[str, tuple[int, int]] = field(default_factory=dict)  # confirmed by PX4
    failed_links: list[str] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    home_set: bool = False
    script_done: bool = False
    _last_link: tuple[int, int] | None = None
    _thread: threading.Thread | None = None

    def start_reader(self) -> None:
        assert self.popen.stdout is not None
        self._thread = threading.Thread(
            target=self._read,
            args=(self.popen.stdout,),
            name=f"px4-{self.vehicle.sysid}",
            daemon=True,
        )
        self._thread.start()

    def _read(self, stream: IO[bytes]) -> None:
        with open(self.log_path, "ab") as log:
            for raw in iter(stream.readline, b""):
                log.write(raw)
                log.flush()
                self._parse(raw.decode(errors="replace"))

    def _parse(self, line: str) -> None:
        want = self.vehicle.links()
        m = _LINK_RE.search(line)
        if m:
            ports = (int(m.group(2)), int(m.group(3)))
            self._last_link = ports
            for name, p in want.items():
                if p == ports:
                    self.links[name] = ports
        if "[mavlink]" in line and "bind failed" in line and self._last_link is not None:
            # PX4 announces the link, then fails to bind it and carries on without it.
            lo, re_ = self._last_link
            self.failed_links.append(f"udp {lo} -> {re_} ({line.strip()})")
            self.links = {n: p for n, p in self.links.items() if p != self._last_link}
        m = _LINK_FAILED_RE.search(line)
        if m:
            self.failed_links.append(f"{m.group(1)} udp {m.group(2)} -> {m.group(3)}")
        if "ERROR" in line and ("[mavlink]" in line or "[px4]" in line):
            self.errors.append(line.strip())
        if "already running" in line:
            self.errors.append(line.strip())
        if "home set" in line:
            self.home_set = True
        if "Startup script returned" in line:
            self.script_done = True

    def join(self, timeout: float) -> None:
        if self._thread is not None:
            self._thread.join(timeout)


def check_ports_free(vehicles: list[Px4Vehicle]) -> None:
    """Every local port PX4 will bind must be free: PX4 itself may bind beside a socket on
    127.0.0.1 and then never receive a datagram."""
    for v in vehicles:
        for name, (local, _) in v.links().items():
            for addr in ("127.0.0.1", "0.0.0.0"):
                with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                    try:
                        s.bind((addr, local))
                    except OSError as e:
                        raise Px4Failure(
                            f"vehicle {v.sysid}: the {name} link's port udp {local} "
                            f"is in use ({e.strerror}); is another run on these "
                            f"ports?"
                        ) from None


def start_instance(
    build: Px4Build, v: Px4Vehicle, params: dict[str, float], bin_dir: Path
) -> Px4Instance:
    v.cwd.mkdir(parents=True, exist_ok=True)
    log_path = v.cwd / "out.log"
    popen = subprocess.Popen(
        [str(build.binary), "-i", str(v.instance), "-d", str(v.cwd.parent / "etc")],
        cwd=v.cwd,
        env=vehicle_env(v, params, bin_dir),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        preexec_fn=_die_with_parent,
    )
    inst = Px4Instance(v, popen, log_path)
    inst.start_reader()
    return inst


def px4_client(
    build: Px4Build, instance: int, module: str, *args: str, timeout: float = 5.0
) -> str:
    """Run PX4's `px4-<module>` client command against one instance; returns its output."""
    r = subprocess.run(
        [f"px4-{module}", "--instance", str(instance), *args],
        executable=str(build.binary),
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )
    return r.stdout + r.stderr


def _listener(build: Px4Build, instance: int, topic: str) -> dict[str, str]:
    out = px4_client(build, instance, "listener", topic, "-n", "1")
    fields: dict[str, str] = {}
    for line in out.splitlines():
        name, sep, value = line.strip().partition(": ")
        if sep:
            fields[name] = value.split(" ")[0]
    return fields


_AGO_RE = re.compile(r"timestamp: (\d+) \(([\d.]+) seconds ago\)")
CLOCK_FILE = "clock.csv"
CLOCK_INTERVAL_S = 5.0


def px4_boot_time(build: Px4Build, instance: int) -> tuple[float, float] | None:
    """(unix time, PX4's boot clock in s) at one moment: what ties its ULog to wall time.

    SIH has no GPS UTC time, and PX4's lockstep clock can fall behind the wall clock on a busy
    machine, so the pair is sampled along the run (clock.csv beside the ULogs).
    """
    t0 = time.time()
    out = px4_client(build, instance, "listener", "vehicle_status", "-n", "1")
    t1 = time.time()
    m = _AGO_RE.search(out)
    if m is None:
        return None
    return (t0 + t1) / 2, int(m.group(1)) * 1e-6 + float(m.group(2))


def sample_clocks(build: Px4Build, vehicles: list[Px4Vehicle]) -> None:
    for v in vehicles:
        pair = px4_boot_time(build, v.instance)
        if pair is None:
            continue
        path = v.cwd / CLOCK_FILE
        new = not path.exists()
        with open(path, "a") as f:
            if new:
                f.write("unix_s,px4_boot_s\n")
            f.write(f"{pair[0]:.6f},{pair[1]:.6f}\n")


def home_position(build: Px4Build, instance: int) -> tuple[float, float, float] | None:
    """PX4's home (lat, lon, alt AMSL) if it has a valid horizontal one."""
    f = _listener(build, instance, "home_position")
    if f.get("valid_hpos") != "True":
        return None
    try:
        return float(f["lat"]), float(f["lon"]), float(f["alt"])
    except (KeyError, ValueError):
        return None


def status_line(build: Px4Build, v: Px4Vehicle) -> str:
    """The built-in simulator's status line, read from one PX4 instance's topics."""
    st = _listener(build, v.instance, "vehicle_status")
    lp = _listener(build, v.instance, "vehicle_local_position")
    ld = _listener(build, v.instance, "vehicle_land_detected")
    bat = _listener(build, v.instance, "battery_status")
    try:
        nav = NAV_STATES.get(int(st["nav_state"]), st["nav_state"])
        armed = "ARMED" if int(st["arming_state"]) == 2 else "disarm"
        n, e, alt = float(lp["x"]), float(lp["y"]), -float(lp["z"])
    except (KeyError, ValueError):
        return f"v{v.sysid:<3} (no reply from PX4 instance {v.instance})"
    landed = {"True": "ON_GROUND", "False": "IN_AIR"}.get(ld.get("landed", ""), "UNDEFINED")
    try:
        battery = f"{float(bat['remaining']) * 100:4.0f}%"
    except (KeyError, ValueError):
        battery = "   -"
    return (
        f"v{v.sysid:<3} {nav:<12} {armed:<6} {landed:<9} N{n:8.1f} E{e:8.1f} "
        f"alt{alt:6.1f} bat{battery} api->{v.api_remote} px4 -i {v.instance}"
    )


class Px4Failure(DussError):
    """A PX4 instance could not start, refused a link or died: the message says which."""


def wait_ready(
    build: Px4Build, instances: list[Px4Instance], timeout_s: float, stop: Callable[[], bool]
) -> float:
    """Wait until every instance confirmed its links and has a home; returns the wait, s."""
    t0 = time.monotonic()
    pending = list(instances)
    while pending:
        for inst in list(pending):
            v = inst.vehicle
            if inst.popen.poll() is not None:
                inst.join(1.0)
                why = "; ".join(inst.errors[-3:]) or f"see {inst.log_path}"
                raise Px4Failure(
                    f"vehicle {v.sysid} (PX4 instance {v.instance}) exited with "
                    f"code {inst.popen.returncode} during boot: {why}"
                )
            missing = [
                f"{n} udp {lo} -> {re_}"
                for n, (lo, re_) in v.links().items()
                if n not in inst.links
            ]
            if inst.failed_links or (inst.script_done and missing):
                refused = inst.failed_links or missing
                detail = "; ".join(e for e in inst.errors if "[mavlink]" in e)[-400:]
                raise Px4Failure(
                    f"vehicle {v.sysid}: PX4 refused the link(s) "
                    f"{', '.join(refused)}"
                    + (f": {detail}" if detail else "")
                    + f" (see {inst.log_path})"
                )
            if not missing and inst.home_set and home_position(build, v.instance) is not None:
                pending.remove(inst)
        if stop():
            raise Px4Failure("interrupted during boot")
        if pending and time.monotonic() - t0 > timeout_s:
            raise Px4Failure(
                f"not ready after {timeout_s:g} s: vehicle(s) "
                f"{[i.vehicle.sysid for i in pending]} have no confirmed links and global "
                f"position (see {', '.join(str(i.log_path) for i in pending)})"
            )
        time.sleep(0.1)
    return time.monotonic() - t0


def stop_instances(instances: list[Px4Instance], grace_s: float = STOP_GRACE_S) -> None:
    """SIGINT every instance, SIGKILL what is left after the grace period; reap all."""
    for inst in instances:
        if inst.popen.poll() is None:
            inst.popen.send_signal(signal.SIGINT)
    deadline = time.monotonic() + grace_s
    for inst in instances:
        try:
            inst.popen.wait(timeout=max(0.05, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            inst.popen.kill()
            inst.popen.wait()
        inst.join(2.0)


def run_px4(
    px4_bin: str,
    cfg: WorldConfig,
    status_interval: float = 5.0,
    duration: float | None = None,
    work_dir: str | Path | None = None,
    ready_timeout: float = READY_TIMEOUT_S,
) -> int:
    """Run cfg.count PX4 SIH instances on cfg's ports until SIGINT/SIGTERM or `duration`."""
    build = Px4Build.locate(px4_bin)
    wd = Path(work_dir) if work_dir is not None else Path(tempfile.mkdtemp(prefix="duss-px4-"))
    wd = wd.resolve()
    if wd == build.binary.parent.parent or build.binary.parent.parent in wd.parents:
        raise ConfigError(f"--work-dir {wd} is inside the PX4 build; choose another directory")
    try:
        wd.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ConfigError(f"--work-dir {wd}: {e.strerror}") from None
    bin_dir = prepare_work_dir(build, wd)
    vehicles = plan_vehicles(cfg, wd)
    stop = threading.Event()

    def _on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGINT, _on_signal)
    signal.signal(signal.SIGTERM, _on_signal)
    print(
        f"duss sitl --px4: starting {cfg.count} PX4 SIH instance(s) of {build.binary} as PX4 "
        f"instances {vehicles[0].instance}..{vehicles[-1].instance}, work dir {wd}",
        flush=True,
    )
    instances: list[Px4Instance] = []
    code = 0
    try:
        check_ports_free(vehicles)
        for v in vehicles:
            instances.append(start_instance(build, v, cfg.params, bin_dir))
        waited = wait_ready(build, instances, ready_timeout, stop.is_set)
        # The built-in simulator's banner, once PX4 has bound its sockets and has a position.
        # PX4 binds every address but sends to localhost only.
        print(
            f"duss sitl: {cfg.count} vehicle(s); API udp 0.0.0.0:{cfg.api_local_base}+i -> "
            f"127.0.0.1:{cfg.api_remote_base}+i; GCS udp 0.0.0.0:{cfg.gcs_local_base}+i -> "
            f"127.0.0.1:{cfg.gcs_port}"
            + ("" if cfg.gcs_link else " (disabled)")
            + f"; real PX4, ready after {waited:.1f} s",
            flush=True,
        )
        for v in vehicles:
            home = home_position(build, v.instance)
            print(
                f"v{v.sysid:<3} px4 -i {v.instance} home {home} links {v.links()} "
                f"log {v.cwd / 'log'}",
                flush=True,
            )
        sample_clocks(build, vehicles)
        t0 = time.monotonic()
        next_status = t0 + status_interval
        next_clock = t0 + CLOCK_INTERVAL_S
        while not stop.is_set():
            stop.wait(0.2)
            now = time.monotonic()
            if now >= next_clock:
                next_clock = now + CLOCK_INTERVAL_S
                sample_clocks(build, vehicles)
            dead = [i for i in instances if i.popen.poll() is not None]
            if dead and not stop.is_set():
                for i in dead:
                    print(
                        f"duss sitl --px4: vehicle {i.vehicle.sysid} (PX4 instance "
                        f"{i.vehicle.instance}) exited with code {i.popen.returncode}; see "
                        f"{i.log_path}",
                        flush=True,
                    )
                code = 1
                break
            if duration is not None and now - t0 >= duration:
                break
            if status_interval > 0 and now >= next_status:
                next_status = now + status_interval
                print(
                    f"--- t={now - t0:7.1f}s px4 instances={len(instances)} (real time)", flush=True
                )
                print("\n".join(status_line(build, v) for v in vehicles), flush=True)
    except Px4Failure as e:
        print(f"duss sitl --px4: {e}", file=sys.stderr, flush=True)
        code = 1
    finally:
        if instances and all(i.popen.poll() is None for i in instances):
            sample_clocks(build, vehicles)
        stop_instances(instances)
    print("duss sitl: stopped", flush=True)
    return code
