"""A Land on `duss sitl` against real PX4 v1.16 SIH, stage by stage, from the Land command to disarm.

    .venv/bin/python bench/landing_fidelity.py --px4 ../shared/px4-v1.16.0-sitl/bin/px4 \
        [--px4-runs 4] [--seeds 8] [--param LNDMC_TRIG_TIME=0.5] [--keep DIR]
    .venv/bin/python bench/landing_fidelity.py --ulogs DIR [--seeds 8]   (PX4 side from kept ULogs)

bench/fidelity.py times a landing to "landed" and "disarmed" as the GCS link reports them; the
stages in between (ground contact, maybe landed), the touchdown itself and the range sensor's
validity are not on the wire. They are in PX4's ULog: vehicle_land_detected, the SIH ground truth
(vehicle_local_position_groundtruth), the estimate and its dist_bottom_valid, the trajectory
setpoint. The same script flies on both: boot, takeoff to 10 m (MIS_TAKEOFF_ALT), 5 s of
hover, Land, until disarmed. PX4 is flown through agent.autopilot (MAVSDK) in real time, run k
after waiting 20 k s once ready (SIH replays the same sensor noise from every boot, so only
the time after boot gives another draw); sitl/ is flown in simulated time through World.tick(),
seed k, and its states are read from the physics.

Rows, in seconds: from the Land command to the true height of 1 m and to touchdown (the true
descent stops on the ground); from touchdown to the range distance's loss (EKF2's
dist_bottom_valid), to ground contact, maybe landed and landed; landed to disarmed
(COM_DISARM_LAND); the whole Land. Also the estimated vz 0.3-0.5 s after touchdown (what the
estimate saw of the stop) and the descent setpoint 1.5 s after touchdown (MPC_LAND_CRWL while
the range is valid, MPC_LAND_SPEED once it is lost).
"""

from __future__ import annotations

import argparse
import asyncio
import math
import shutil
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from px4_lab import Px4Instance, dataset, take_off, wait_armable  # noqa: E402
from pyulog import ULog  # noqa: E402

from agent.autopilot import Autopilot  # noqa: E402
from duss.stack import Ports, world_ports  # noqa: E402
from sitl.modes import NavState  # noqa: E402
from sitl.world import World, WorldConfig  # noqa: E402

HOME = (47.397742, 8.545594, 488.0)
ALT = 10.0
HOVER_S = 5.0
STAGGER_S = 20.0
NAV_STATE_AUTO_LAND = 18  # vehicle_status.nav_state
ROWS: tuple[tuple[str, str], ...] = (
    ("to_1m", "Land -> true height 1 m, s"),
    ("to_td", "Land -> touchdown, s"),
    ("crawl", "1 m -> touchdown, s"),
    ("vz_after", "estimated vz 0.3-0.5 s after touchdown, m/s"),
    ("range_lost", "touchdown -> range distance invalid, s"),
    ("sp_after", "descent setpoint 1.5 s after touchdown, m/s"),
    ("gc", "touchdown -> ground contact, s"),
    ("ml", "ground contact -> maybe landed, s"),
    ("ld", "maybe landed -> landed, s"),
    ("disarm", "landed -> disarmed, s"),
    ("total", "Land -> disarmed, s"),
)


def _rows(
    t: np.ndarray,
    h: np.ndarray,
    vz: np.ndarray,
    est_vz: np.ndarray,
    sp_vz: np.ndarray,
    range_ok: np.ndarray,
    stages: dict[str, np.ndarray],
    armed: np.ndarray,
) -> dict[str, float]:
    """The rows from series sampled on one clock that starts at the Land command (t = 0):
    true height and vz (NED), estimated vz, setpoint vz, range validity, the three stages and
    the arming state (bool arrays)."""

    def first(mask: np.ndarray, after: float = 0.0) -> float:
        k = np.nonzero(mask & (t >= after))[0]
        return float(t[k[0]]) if len(k) else math.nan

    def at(x: np.ndarray, when: float) -> float:
        return float(np.interp(when, t, x)) if math.isfinite(when) else math.nan

    # touchdown: the true descent stops (it had been > 0.1 m/s a few samples before)
    was_moving = np.concatenate([np.zeros(5, dtype=bool), vz[:-5] > 0.1])
    td = first((vz < 0.03) & was_moving & (h < 0.1))
    gc = first(stages["ground_contact"], td)
    ml = first(stages["maybe_landed"], gc)
    ld = first(stages["landed"], ml)
    off = first(~armed, ld)
    t1 = first(h < 1.0)
    w = (t >= td + 0.3) & (t <= td + 0.5)
    return {
        "to_1m": t1,
        "to_td": td,
        "crawl": td - t1,
        "vz_after": float(est_vz[w].mean()) if w.any() else math.nan,
        "range_lost": first(~range_ok, td - 1.0) - td,
        "sp_after": at(sp_vz, td + 1.5),
        "gc": gc - td,
        "ml": ml - gc,
        "ld": ld - ml,
        "disarm": off - ld,
        "total": off,
    }


# ------------------------------------------------------------------------------ sitl/
def fly_sitl(seed: int, params: dict[str, float], port_base: int) -> dict[str, float]:
    """One landing in simulated time, sampled every tick."""
    w = World(
        WorldConfig(
            count=1, **world_ports(Ports.block(port_base)), gcs_link=False, seed=seed, params=params
        )
    )

    def until(done: Callable[[], bool], seconds: float, what: str) -> None:
        end = w.sim_time + seconds
        while not done():
            if w.sim_time > end:
                raise TimeoutError(f"sitl/ seed {seed}: no {what} in {seconds:.0f} s")
            w.tick()

    try:
        v, ph = w.vehicles[0], w.phys
        until(lambda: v.home is not None and v.can_arm() is None, 30.0, "health ok")
        v.params["MIS_TAKEOFF_ALT"] = ALT
        v.arm(False)
        for _ in range(5):
            w.tick()
        v.takeoff(math.nan, math.nan, math.nan)
        until(lambda: v.nav_state == NavState.AUTO_LOITER, 60.0, "takeoff")
        for _ in range(round(HOVER_S / w.dt)):
            w.tick()
        t0 = w.sim_time
        v.land()
        cols: list[tuple[float, ...]] = []
        while w.sim_time - t0 < 90.0:
            w.tick()
            cols.append(
                (
                    w.sim_time - t0,
                    -float(ph.pos[0, 2]),
                    float(ph.vel[0, 2]),
                    float(ph.est_vel[0, 2]),
                    float(ph.sp_vel[0, 2]),
                    float(ph.range_valid[0]),
                    float(ph.ground_contact[0]),
                    float(ph.maybe_landed[0]),
                    float(ph.landed[0]),
                    float(v.armed),
                )
            )
            if not v.armed:
                break
        a = np.array(cols)
        b = a[:, 5:] > 0.5
        stages = {"ground_contact": b[:, 1], "maybe_landed": b[:, 2], "landed": b[:, 3]}
        return _rows(a[:, 0], a[:, 1], a[:, 2], a[:, 3], a[:, 4], b[:, 0], stages, b[:, 4])
    finally:
        w.close()


# ------------------------------------------------------------------------------- PX4
async def fly_px4(
    binary: Path, run: int, params: dict[str, float], port_base: int, dest: Path
) -> Path:
    """One landing on a fresh PX4 instance (its own temporary directory, removed after);
    returns its ULog, copied to dest."""
    px4 = Px4Instance.start(binary, 80 + run, port_base, port_base + 1, HOME, params)
    ap = Autopilot(f"udpin://127.0.0.1:{port_base + 1}")
    try:
        await ap.connect(30.0)
        await wait_armable(ap)
        await asyncio.sleep(STAGGER_S * run)
        await take_off(ap, ALT)
        await asyncio.sleep(HOVER_S)
        await ap.land()
        end = time.monotonic() + 90
        while ap.snapshot().armed and time.monotonic() < end:
            await asyncio.sleep(0.2)
        await asyncio.sleep(1.0)  # the log's last second after disarm
    finally:
        ap.close()
        px4.stop()
        logs = px4.ulogs()
        if logs:
            dest.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(logs[-1], dest)
        px4.cleanup()
    if not logs:
        raise RuntimeError(f"PX4 run {run} left no ULog")
    return dest


def _topic(u: ULog, name: str) -> dict[str, np.ndarray]:
    d = dataset(u, name)
    if d is None:
        raise ValueError(f"no {name} in the ULog")
    return d


def px4_rows(path: Path) -> dict[str, float]:
    """The rows of one PX4 landing, every series resampled on the ground truth's clock."""
    u = ULog(str(path))
    st = _topic(u, "vehicle_status")
    ts = st["timestamp"] / 1e6
    land = np.nonzero(st["nav_state"] == NAV_STATE_AUTO_LAND)[0]
    if not len(land):
        raise ValueError(f"{path}: no Land in the log")
    t0 = ts[land[0]]
    gt = _topic(u, "vehicle_local_position_groundtruth")
    t = gt["timestamp"] / 1e6
    keep = t >= t0
    t, gz, gvz = t[keep], gt["z"][keep], gt["vz"][keep]
    lp = _topic(u, "vehicle_local_position")
    ld = _topic(u, "vehicle_land_detected")
    sp = _topic(u, "trajectory_setpoint")

    def held(d: dict[str, np.ndarray], key: str) -> np.ndarray:
        """d[key] as last published at each ground-truth sample."""
        tt = d["timestamp"] / 1e6
        k = np.clip(np.searchsorted(tt, t, side="right") - 1, 0, len(tt) - 1)
        return np.asarray(d[key], dtype=float)[k]

    ground = float(np.max(gz))  # NED: the ground is the lowest point the truth reaches
    return _rows(
        t - t0,
        ground - gz,
        gvz,
        held(lp, "vz"),
        held(sp, "velocity[2]"),
        held(lp, "dist_bottom_valid") > 0.5,
        {k: held(ld, k) > 0.5 for k in ("ground_contact", "maybe_landed", "landed")},
        held(st, "arming_state") == 2,  # ARMING_STATE_ARMED
    )


# ----------------------------------------------------------------------------- report
def table(sitl: list[dict[str, float]], px4: list[dict[str, float]]) -> str:
    def stats(runs: list[dict[str, float]], key: str) -> tuple[str, str]:
        x = [r[key] for r in runs if math.isfinite(r.get(key, math.nan))]
        if not x:
            return "-", "-"
        return f"{np.mean(x):.2f}", f"{min(x):.2f}..{max(x):.2f}"

    out = [
        f"| row | sitl/ mean ({len(sitl)} seeds) | sitl/ min..max "
        f"| PX4 mean ({len(px4)} runs) | PX4 min..max |",
        "|---|---:|---:|---:|---:|",
    ]
    for key, label in ROWS:
        sm, sr = stats(sitl, key)
        pm, pr = stats(px4, key)
        out.append(f"| {label} | {sm} | {sr} | {pm} | {pr} |")
    return "\n".join(out)


def _params(items: list[str]) -> dict[str, float]:
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep:
            raise SystemExit(f"--param {item}: expected NAME=VALUE")
        try:
            out[name] = float(value)
        except ValueError:
            raise SystemExit(f"--param {item}: {value!r} is not a number") from None
    return out


async def _px4_runs(
    a: argparse.Namespace, params: dict[str, float], into: Path
) -> list[dict[str, float]]:
    rows = []
    for k in range(a.px4_runs):
        print(
            f"  PX4 run {k} (waits {STAGGER_S * k:.0f} s once ready)", file=sys.stderr, flush=True
        )
        log = await fly_px4(a.px4, k, params, a.port_base + 10 * k, into / f"px4-{k}.ulg")
        rows.append(px4_rows(log))
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--px4", type=Path, help="the px4 binary (fly PX4 too)")
    p.add_argument("--px4-runs", type=int, default=4)
    p.add_argument("--ulogs", type=Path, help="a --keep directory: PX4's side from its ULogs")
    p.add_argument("--keep", type=Path, help="copy PX4's ULogs here")
    p.add_argument("--seeds", type=int, default=8)
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE")
    p.add_argument("--port-base", type=int, default=56000)
    a = p.parse_args(argv)
    params = _params(a.param)
    sitl = []
    for s in range(a.seeds):
        sitl.append(fly_sitl(s, params, a.port_base + 100 + 100 * s))
        print(f"  sitl/ seed {s}: done", file=sys.stderr, flush=True)
    px4: list[dict[str, float]] = []
    if a.ulogs is not None:
        px4 = [px4_rows(f) for f in sorted(a.ulogs.glob("*.ulg"))]
    elif a.px4 is not None:
        with tempfile.TemporaryDirectory(prefix="landing-fidelity-") as tmp:
            px4 = asyncio.run(_px4_runs(a, params, a.keep or Path(tmp)))
    shown = ", ".join(f"{k}={v:g}" for k, v in params.items()) or "PX4's defaults"
    print(f"\nLand from {ALT:g} m, {shown}\n")
    print(table(sitl, px4))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
