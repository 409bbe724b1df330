"""`duss sitl --px4 PATH`: run real PX4 SITL SIH quadrotors with the same port layout.

Best effort for users who built PX4 (`make px4_sitl_default`): instance i runs in
BUILD/instance_i as `bin/px4 -i i -d BUILD/etc` with the SIH quadrotor airframe (10040), as
PX4's Tools/simulation/sitl_multiple_run.sh does. PX4's own rc opens the default links
(API 14580+i -> 14540+i, but 14549 for every i >= 10; GCS 18570+i -> 14550). When the requested
ports differ from those (other bases, or i >= 10), an extra link with the requested ports is
added through PX4's `mavlink start` client command (bound 1000 above the requested local
port when PX4's own link already holds it), so clients of the simulator can use PX4 unchanged. Each instance's SIH home is set from the layout (SIH_LOC_*).
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pymap3d

from duss.errors import ConfigError
from sitl.world import WorldConfig, layout_positions


def _client(build: Path, i: int, *args: str) -> None:
    """Run a PX4 client command (px4-<module>) against instance i; failures are reported."""
    exe = build / "bin" / f"px4-{args[0]}"
    r = subprocess.run([str(exe), "--instance", str(i), *args[1:]], capture_output=True,
                       text=True, timeout=10, check=False)
    if r.returncode != 0:
        print(f"px4 instance {i}: `{' '.join(args)}` failed: {r.stderr.strip() or r.stdout}",
              flush=True)


def run_px4(px4_bin: str, cfg: WorldConfig, status_interval: float = 5.0,
            duration: float | None = None) -> int:
    binary = Path(px4_bin).resolve()
    if not binary.is_file() or not os.access(binary, os.X_OK):
        raise ConfigError(f"--px4: {px4_bin} is not an executable PX4 binary")
    build = binary.parent.parent
    etc = build / "etc"
    if not (etc / "init.d-posix" / "rcS").is_file():
        raise ConfigError(f"--px4: {etc}/init.d-posix/rcS not found (expected a PX4 build dir)")
    enu = layout_positions(cfg.count, cfg.layout, cfg.spacing)
    lat, lon, alt = pymap3d.enu2geodetic(enu[:, 0], enu[:, 1], np.zeros(cfg.count), *cfg.home)
    children: list[subprocess.Popen[bytes]] = []
    stop = False

    def _on_signal(signum: int, frame: object) -> None:
        nonlocal stop
        stop = True

    signal.signal(signal.SIGINT, _on_signal)
    signal.signal(signal.SIGTERM, _on_signal)
    try:
        for i in range(cfg.count):
            wd = build / f"instance_{i}"
            wd.mkdir(exist_ok=True)
            env = dict(os.environ, PX4_SYS_AUTOSTART="10040", PX4_SIM_MODEL="sihsim_quadx",
                       PX4_SIMULATOR="sihsim")
            log = open(wd / "out.log", "wb")  # noqa: SIM115 - lives as long as the child
            children.append(subprocess.Popen([str(binary), "-i", str(i), "-d", str(etc)],
                                             cwd=wd, env=env, stdout=log,
                                             stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                             start_new_session=True))
        time.sleep(5.0)  # PX4 boots in about 4.4 s
        for i in range(cfg.count):
            _client(build, i, "param", "set", "SIH_LOC_LAT0", f"{float(lat[i]):.7f}")
            _client(build, i, "param", "set", "SIH_LOC_LON0", f"{float(lon[i]):.7f}")
            _client(build, i, "param", "set", "SIH_LOC_H0", f"{float(alt[i]):.2f}")
            for k, v in cfg.params.items():
                _client(build, i, "param", "set", k, f"{v:g}")
            api_local, api_remote = cfg.api_local_base + i, cfg.api_remote_base + i
            if (api_local, api_remote) != (14580 + i, 14540 + i if i <= 9 else 14549):
                if api_local == 14580 + i:  # PX4's own link holds it (i >= 10): shift
                    api_local += 1000
                _client(build, i, "mavlink", "start", "-x", "-u", str(api_local),
                        "-r", "4000000", "-f", "-m", "onboard", "-o", str(api_remote))
            gcs_local = cfg.gcs_local_base + i
            if cfg.gcs_link and (gcs_local, cfg.gcs_port) != (18570 + i, 14550):
                if gcs_local == 18570 + i:
                    gcs_local += 1000
                _client(build, i, "mavlink", "start", "-x", "-u", str(gcs_local), "-r",
                        "4000000", "-f", "-o", str(cfg.gcs_port))
        print(f"duss sitl --px4: {cfg.count} PX4 SIH instance(s) from {build}", flush=True)
        t0 = time.monotonic()
        while not stop:
            time.sleep(0.2)
            if duration is not None and time.monotonic() - t0 >= duration:
                break
            dead = [i for i, c in enumerate(children) if c.poll() is not None]
            if dead:
                print(f"duss sitl --px4: instance(s) {dead} exited; see instance_N/out.log",
                      flush=True)
                return 1
    finally:
        for c in children:
            if c.poll() is None:
                os.killpg(c.pid, signal.SIGINT)
        deadline = time.monotonic() + 5.0
        for c in children:
            try:
                c.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                os.killpg(c.pid, signal.SIGKILL)
                c.wait()
    return 0
