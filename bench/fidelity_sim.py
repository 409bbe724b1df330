"""bench/fidelity.py's single-vehicle flight in simulated time, over many seeds.

bench/fidelity.py flies one MAVSDK script on `duss sitl` and on real PX4 in real time: about four
minutes a run, one draw of the estimator's random error per run. The rows that error drives
(displacements, overshoots, the hover's estimate error) need many draws before a model change
can be told from luck. This flies the same script through `World.tick()` with the commander's
own calls (no MAVLink, no clock: a run is seconds of CPU) and scores it with fidelity.py's
analysis, so every row is seen as sitl/'s mean and spread over `--seeds` draws, beside the PX4
runs of a `bench/fidelity.py --save` if given. It is what the model predicts; bench/fidelity.py
on the real processes stays the judge (it also has the rows this cannot fly: boot to ready,
the formation hold).

    .venv/bin/python bench/fidelity_sim.py --seeds 10 [--against DIR/metrics.json]
        [--model drive_tau=3,3,0.45 ...] [--param MPC_XY_VEL_P_ACC=1.8 ...] [--ideal]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pymap3d

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from fidelity import (  # noqa: E402
    HOLD,
    OFFBOARD,
    ROWS,
    TAKEOFF,
    TAKEOFF_ALT,
    VELOCITY_STEPS,
    Autopilot,
    Flight,
    Monitor,
    single_metrics,
)

from duss.errors import DussError  # noqa: E402
from duss.stack import Ports, world_ports  # noqa: E402
from sitl import NavState, World, WorldConfig  # noqa: E402
from sitl.estimator import PX4_SIH_ESTIMATOR, EstimatorModel  # noqa: E402
from sitl.modes import custom_mode  # noqa: E402
from sitl.vehicle import OffboardSetpoint  # noqa: E402

SAMPLE_HZ = 50.0  # what the monitor asks of the GCS link
SETPOINT_HZ = 20.0  # MAVSDK's offboard resend rate
NAN3 = (math.nan, math.nan, math.nan)


class SimFlight:
    """One vehicle in a World, flown by the script of bench/fidelity.py's `single_flight` and
    recorded into a fidelity Monitor as the GCS link would fill it (so its analysis and its
    event look-ups run unchanged)."""

    def __init__(self, world: World, rng: np.random.Generator) -> None:
        self.w = world
        self.v = world.vehicles[0]
        self.sp: OffboardSetpoint | None = None  # MAVSDK's offboard stream (None: stopped)
        self.mon = Monitor.replay({"series": {}, "texts": [], "modes": []}, self.v.sysid)
        # estimate and truth in NED: GLOBAL_POSITION_INT and HIL_STATE_QUATERNION are
        # geodetic on the wire, converted in one batch by `finish`
        self._ned: dict[str, list[tuple[float, ...]]] = {
            "GLOBAL_POSITION_INT": [],
            "HIL_STATE_QUATERNION": [],
        }
        self._next_hb = float(rng.uniform(0.0, 1.0))  # heartbeats at 1 Hz, at any phase
        self._k = 0
        self._per_sp = round(1.0 / (SETPOINT_HZ * world.dt))
        self._per_row = round(1.0 / (SAMPLE_HZ * world.dt))
        sink = self.v.statustext_sink

        def on_text(sysid: int, sev: int, text: str) -> None:
            self.mon.add_text(self.w.sim_time, sysid, text)
            sink(sysid, sev, text)

        self.v.statustext_sink = on_text

    # -- time --------------------------------------------------------------------------
    @property
    def now(self) -> float:
        return self.w.sim_time

    def tick(self) -> None:
        w, v = self.w, self.v
        if self.sp is not None and self._k % self._per_sp == 0:
            v.offboard_setpoint(self.sp)
        w.tick()
        self._k += 1
        t = w.sim_time
        if self._k % self._per_row == 0:
            self._sample(t)
        if t >= self._next_hb:
            self._next_hb += 1.0
            self.mon.add_mode(t, v.sysid, custom_mode(v.nav_state), bool(v.armed))

    def run(self, seconds: float) -> None:
        for _ in range(round(seconds / self.w.dt)):
            self.tick()

    def until(self, pred: Callable[[], Any], timeout: float, what: str) -> Any:
        end = self.now + timeout
        while self.now < end:
            got = pred()
            if got:
                return got
            self.tick()
        raise TimeoutError(f"simulated {timeout:.0f} s without {what}")

    def _sample(self, t: float) -> None:
        ph, i, sid, add = self.w.phys, 0, self.v.sysid, self.mon.add
        est = (t, *map(float, ph.est_pos[i]), *map(float, ph.est_vel[i]))
        add(sid, "LOCAL_POSITION_NED", est)
        add(sid, "ATTITUDE", (t, float(ph.roll[i]), float(ph.pitch[i]), float(ph.yaw[i])))
        add(sid, "EXTENDED_SYS_STATE", (t, float(int(self.v.landed_state))))
        self._ned["GLOBAL_POSITION_INT"].append(est)
        self._ned["HIL_STATE_QUATERNION"].append(
            (t, *map(float, ph.pos[i]), *map(float, ph.vel[i]))
        )

    def finish(self) -> Monitor:
        """The monitor with the geodetic series added (GLOBAL_POSITION_INT also carries the
        height above home, as on the wire)."""
        lat0, lon0, alt0 = self.v.origin
        home_alt = self.v.home.alt if self.v.home is not None else alt0
        for typ, rows in self._ned.items():
            a = np.array(rows, dtype=float)
            lat, lon, alt = pymap3d.ned2geodetic(a[:, 1], a[:, 2], a[:, 3], lat0, lon0, alt0)
            cols = [a[:, 0], lat, lon, alt, a[:, 4], a[:, 5], a[:, 6]]
            if typ == "GLOBAL_POSITION_INT":
                cols.append(alt - home_alt)
            for row in np.stack(cols, axis=1).tolist():
                self.mon.add(self.v.sysid, typ, tuple(row))
        return self.mon

    # -- the script ----------------------------------------------------------------------
    def takeoff(self, fl: Flight, tag: str) -> None:
        v = self.v
        v.params["MIS_TAKEOFF_ALT"] = TAKEOFF_ALT  # MAVSDK's set_takeoff_altitude
        fl.ev[f"{tag}arm"] = self.now
        v.arm(False)
        self.run(0.05)  # MAVSDK waits for the arm ack before it sends the takeoff
        v.takeoff(math.nan, math.nan, math.nan)
        sid, t_arm = v.sysid, fl.ev[f"{tag}arm"]
        t_tko = self.until(
            lambda: self.mon.first_mode(sid, t_arm, lambda m, a: m == TAKEOFF), 10, "Takeoff mode"
        )
        fl.ev[f"{tag}takeoff_hold"] = self.until(
            lambda: self.mon.first_mode(sid, t_tko, lambda m, a: m == HOLD),
            40,
            "Hold after takeoff",
        )

    def fly(self, fl: Flight, hover_s: float) -> None:
        v, mon, sid = self.v, self.mon, self.v.sysid
        self.until(lambda: v.home is not None and v.can_arm() is None, 30, "health ok")
        fl.ev["ready"] = self.now
        self.takeoff(fl, "")
        fl.ev["hover_start"] = self.now
        self.run(hover_s)
        fl.ev["hover_end"] = self.now
        self.sp = _vel(0.0, 0.0, 0.0, 0.0)
        self.run(0.05)
        v.set_mode(NavState.OFFBOARD)
        self.run(3.0)
        for a, b in ((0.0, 90.0), (90.0, 0.0)):
            t = self.now
            self.sp = _vel(0.0, 0.0, 0.0, b)
            self.run(5.0)
            fl.yaw_steps.append((a, b, t, self.now))
        for name, axis, vec, on_s, after_s in VELOCITY_STEPS:
            t_cmd = self.now
            self.sp = _vel(*vec, 0.0)
            self.run(on_s)
            t_zero = self.now
            self.sp = _vel(0.0, 0.0, 0.0, 0.0)
            self.run(after_s)
            fl.steps.append((name, axis, abs(sum(vec)), t_cmd, t_zero, self.now))
        self.sp = None  # MAVSDK's offboard stop: Hold, and the stream ends
        v.set_mode(NavState.AUTO_LOITER)
        self.run(2.0)
        ph = self.w.phys
        n, e, d = (float(x) for x in ph.est_pos[0])
        lat0, lon0, alt0 = v.origin
        tgt = (n, e + 20.0, -(v.home_alt - alt0) - 20.0 if v.home else d)
        lat, lon, alt = pymap3d.ned2geodetic(*tgt, lat0, lon0, alt0)
        fl.ev["goto"] = self.now
        v.do_reposition(float(lat), float(lon), float(alt), 90.0, -1.0)

        def arrived() -> bool:
            p = ph.est_pos[0]
            return math.hypot(p[0] - tgt[0], p[1] - tgt[1]) < 1.0 and abs(p[2] - tgt[2]) < 0.5

        fl.ev["goto_arrived"] = self.until(lambda: arrived() and self.now, 60, "goto")
        self.run(3.0)
        fl.ev["rtl"] = self.now
        v.rtl()
        t = fl.ev["rtl"] + 1
        fl.ev["rtl_landed"] = self.until(lambda: mon.first_landed(sid, t), 180, "RTL landing")
        fl.ev["rtl_disarmed"] = self.until(
            lambda: mon.first_mode(sid, t, lambda m, a: not a), 30, "RTL disarm"
        )
        self.run(2.0)
        self.takeoff(fl, "2_")
        self.sp = _vel(0.0, 0.0, 0.0, 0.0)
        self.run(0.05)
        v.set_mode(NavState.OFFBOARD)
        t = self.now
        self.until(lambda: mon.first_mode(sid, t - 0.5, lambda m, a: m == OFFBOARD), 10, "OFFBOARD")
        self.run(2.0)
        self.sp = None  # the client is gone
        fl.ev["setpoints_stop"] = t = self.now
        fl.ev["failsafe"] = self.until(
            lambda: mon.first_text(sid, "ailsafe", t), 10, "failsafe text"
        )
        fl.ev["fallback_mode"] = self.until(
            lambda: mon.first_mode(sid, t, lambda m, a: m != OFFBOARD), 10, "leaving OFFBOARD"
        )
        fl.ev["loss_landed"] = self.until(lambda: mon.first_landed(sid, t), 60, "landing")
        fl.ev["loss_disarmed"] = self.until(
            lambda: mon.first_mode(sid, t, lambda m, a: not a), 30, "disarm"
        )


def _vel(n: float, e: float, d: float, yaw_deg: float) -> OffboardSetpoint:
    return OffboardSetpoint(NAN3, (n, e, d), NAN3, math.radians(yaw_deg), math.nan)


class _Quiet(dict[str, float]):
    """Flight's event dict without the progress line per event (a run is a second here)."""


def fly_one(
    seed: int,
    model: EstimatorModel | None,
    params: dict[str, float],
    hover_s: float,
    port_base: int,
) -> dict[str, float]:
    cfg = WorldConfig(
        count=1,
        **world_ports(Ports.block(port_base)),
        gcs_link=False,
        seed=seed,
        ideal=model is None,
        params=params,
    )
    w = World(cfg)
    try:
        if model is not None:
            w.phys.estimator.model = model
        sim = SimFlight(w, np.random.default_rng(seed + 7919))
        fl = Flight(ev=_Quiet())
        sim.fly(fl, hover_s)
        ap = Autopilot("sitl", Ports(), 1, math.nan, lambda: None)
        return single_metrics(ap, sim.finish(), fl)
    finally:
        w.close()


def _model_with(overrides: list[str]) -> EstimatorModel:
    """PX4_SIH_ESTIMATOR with `--model FIELD=V[,V,V]` changes (one value: every axis)."""
    m = PX4_SIH_ESTIMATOR
    changes: dict[str, Any] = {}
    for ov in overrides:
        name, _, value = ov.partition("=")
        if name not in vars(m):
            raise SystemExit(f"fidelity_sim: no estimator field {name!r} (have {sorted(vars(m))})")
        vals = _floats(ov, value)
        if np.ndim(getattr(m, name)) == 0:
            changes[name] = vals[0]
        elif len(vals) in (1, 3):
            changes[name] = tuple(vals * (3 // len(vals)))
        else:
            raise SystemExit(f"fidelity_sim: --model {ov}: give one value or three (N, E, D)")
    return m.replace(**changes)


def _floats(arg: str, value: str) -> list[float]:
    try:
        return [float(x) for x in value.split(",")]
    except ValueError:
        raise SystemExit(f"fidelity_sim: {arg!r}: expected NAME=NUMBER[,NUMBER...]") from None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--hover-s", type=float, default=60.0)
    ap.add_argument("--against", type=Path, default=None, help="a fidelity.py metrics.json")
    ap.add_argument("--model", action="append", default=[], help="estimator field=v[,v,v]")
    ap.add_argument("--param", action="append", default=[], help="NAME=VALUE")
    ap.add_argument("--ideal", action="store_true")
    ap.add_argument("--port-base", type=int, default=57000)
    ap.add_argument("--json", type=Path, default=None, help="write the per-seed metrics here")
    a = ap.parse_args()
    model = None if a.ideal else _model_with(a.model)
    params = {p.partition("=")[0]: _floats(p, p.partition("=")[2])[0] for p in a.param}
    runs: list[dict[str, float]] = []
    for s in range(a.first_seed, a.first_seed + a.seeds):
        try:
            runs.append(fly_one(s, model, params, a.hover_s, a.port_base))
        except DussError as exc:  # a bad --param, a port in use: one line, not a traceback
            raise SystemExit(f"fidelity_sim: {exc}") from None
        print(f"  seed {s}: done", file=sys.stderr, flush=True)
    px4: list[dict[str, float]] = []
    if a.against is not None:
        px4 = json.loads(a.against.read_text()).get("px4", [])
    print(f"\nsitl/ in simulated time: {len(runs)} seeds; PX4 runs: {len(px4)}\n")
    print("| row | sitl/ mean | sitl/ min..max | PX4 mean | PX4 min..max | ratio |")
    print("|---|---:|---:|---:|---:|---:|")
    for key, label in ROWS:
        o = [r[key] for r in runs if math.isfinite(r.get(key, math.nan))]
        p = [r[key] for r in px4 if math.isfinite(r.get(key, math.nan))]
        if not o:
            continue
        om, pm = float(np.mean(o)), float(np.mean(p)) if p else math.nan
        ratio = f"{om / pm:.2f}" if p and abs(pm) > 1e-9 else "-"
        pr = f"{min(p):.2f}..{max(p):.2f}" if p else "-"
        print(f"| {label} | {om:.2f} | {min(o):.2f}..{max(o):.2f} | {pm:.2f} | {pr} | {ratio} |")
    if a.json is not None:
        a.json.write_text(json.dumps({"sitl": runs}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
