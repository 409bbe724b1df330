"""One real PX4 SITL SIH vehicle, measured the way an agent sees it (offboard velocity, MAVSDK).

What it measures, each on its own segment of one flight at 10 m:
  hover     v_cmd = 0: estimate noise/drift vs SIH ground truth (ULog), true wander.
  hold k    v_cmd = clip(k (slot - p_est), 3 m/s), k in --gains: the one-vehicle slot error the
            formation loop would see, against the gain (estimate and truth).
  steps     +-1 m/s east steps: rise time, overshoot, delay of the velocity response.
  sines     0.5 m/s sines at --freqs: gain and phase of v_est/v_cmd as received by the host,
            i.e. the plant the formation loop closes around (transport + PX4 + EKF output).
Telemetry as the agent asks for it: GLOBAL_POSITION_INT at 20 Hz through agent.autopilot.

Usage: python bench/px4_response.py --px4 ../shared/px4-v1.16.0-sitl/bin/px4 \
           [--instance 70] [--api-local 14650 --api-remote 14610] [--out runs/px4-response]
       python bench/px4_response.py --analyse runs/px4-response   (re-analyse a recorded run)
Writes host.csv (host samples), segments.csv and the ULog(s) to --out, then prints the tables.
"""

from __future__ import annotations

import argparse
import asyncio
import csv
import math
import time
from pathlib import Path

import numpy as np
from px4_lab import (
    BANDS,
    Px4Instance,
    band_rms,
    estimate_error,
    read_track,
    sine_fit,
    take_off,
    wait_armable,
    welch,
    xcorr_lag,
)

from agent.autopilot import Autopilot
from agent.frames import SwarmFrame, enu_to_ned, ned_to_enu
from agent.velocity_bias import VelocityBiasObserver

HOME = (47.397742, 8.545594, 488.0)
ALT = 10.0
SAMPLE_HZ = 100.0  # host poll rate of the telemetry snapshot (new samples only are kept)
CMD_HZ = 20.0  # the agent's control rate
SKIP_S = 10.0  # the start of each hold segment (return to the slot) is not scored


class Recorder:
    """Host-side samples: every new telemetry sample plus the command in force."""

    def __init__(self, ap: Autopilot, frame: SwarmFrame) -> None:
        self.ap, self.frame = ap, frame
        self.rows: list[tuple[float, ...]] = []
        self.cmd = (0.0, 0.0)
        self.segment = ""
        self.segments: list[tuple[str, float, float]] = []
        self._last_pt = math.nan
        self.sample_t = math.nan  # time.monotonic() of the newest telemetry sample
        self.yaw_deg = 0.0

    def own(self) -> tuple[float, float, float, float, float] | None:
        s = self.ap.snapshot()
        if not math.isfinite(s.position_t):
            return None
        x, y, z = self.frame.geodetic_to_enu(s.lat, s.lon, s.alt_amsl)
        vx, vy, _ = ned_to_enu(*s.vel_ned)
        self.sample_t = s.position_t
        return x, y, z, vx, vy

    async def run(self) -> None:
        while True:
            s = self.ap.snapshot()
            if math.isfinite(s.position_t) and s.position_t != self._last_pt:
                self._last_pt = s.position_t
                x, y, z = self.frame.geodetic_to_enu(s.lat, s.lon, s.alt_amsl)
                vx, vy, _ = ned_to_enu(*s.vel_ned)
                wall = time.time() - (time.monotonic() - s.position_t)
                self.rows.append((wall, x, y, z, vx, vy, *self.cmd))
            await asyncio.sleep(1.0 / SAMPLE_HZ)

    def send(self, vx: float, vy: float, z_err: float) -> None:
        self.cmd = (vx, vy)
        vz = max(-1.0, min(1.0, 0.8 * z_err))
        self.ap.set_velocity_ned(*enu_to_ned(vx, vy, vz), self.yaw_deg)

    async def segment_run(self, name: str, seconds: float, law: object) -> None:
        """Run `law(t, own) -> (vx, vy)` at CMD_HZ for `seconds`, as segment `name`."""
        t0 = time.time()
        self.segment = name
        loop = asyncio.get_running_loop()
        nxt = loop.time()
        while time.time() - t0 < seconds:
            own = self.own()
            if own is not None:
                vx, vy = law(time.time() - t0, own)  # type: ignore[operator]
                self.send(vx, vy, ALT - own[2])
            nxt += 1.0 / CMD_HZ
            await asyncio.sleep(max(0.0, nxt - loop.time()))
        self.segments.append((name, t0, time.time()))
        print(f"  segment {name}: {time.time() - t0:.1f} s", flush=True)


async def fly(args: argparse.Namespace, out: Path) -> Path:
    params = {}
    for item in args.param:
        name, _, value = item.partition("=")
        params[name] = float(value)
    px4 = Px4Instance.start(
        Path(args.px4), args.instance, args.api_local, args.api_remote, HOME, params
    )
    print(f"PX4 instance {args.instance} in {px4.workdir}", flush=True)
    ap = Autopilot(f"udpin://127.0.0.1:{args.api_remote}")
    try:
        await ap.connect(30.0)
        await ap.configure_rates(20.0)
        frame = SwarmFrame(*HOME)
        rec = Recorder(ap, frame)
        task = asyncio.create_task(rec.run())
        await wait_armable(ap)
        await take_off(ap, ALT)
        await asyncio.sleep(3.0)
        hdg = ap.heading_deg()
        rec.yaw_deg = hdg if math.isfinite(hdg) else 0.0
        rec.send(0.0, 0.0, 0.0)
        await ap.start_offboard()
        own = rec.own()
        assert own is not None
        slot = (own[0], own[1])

        def zero(t: float, o: tuple[float, ...]) -> tuple[float, float]:
            return 0.0, 0.0

        await rec.segment_run("settle", 10.0, zero)
        await rec.segment_run("hover", args.hover_s, zero)
        for spec in args.holds:
            k, _, w = spec.partition(":")
            obs = VelocityBiasObserver(float(w or 0.0), 1.0)

            def hold(
                t: float, o: tuple[float, ...], k: float = float(k), obs: VelocityBiasObserver = obs
            ) -> tuple[float, float]:
                obs.update(rec.sample_t, o[0], o[1], o[3], o[4])
                cx, cy = obs.bias
                vx, vy = k * (slot[0] - o[0]), k * (slot[1] - o[1])
                n = math.hypot(vx, vy)
                if n > 3:
                    vx, vy = vx * 3 / n, vy * 3 / n
                return vx - cx, vy - cy

            await rec.segment_run(f"hold_{spec}", args.hold_s, hold)
        # Velocity steps east, around the slot.
        await rec.segment_run(
            "steps",
            24.0,
            lambda t, o: ((1.0 if (t % 12.0) < 6.0 else -1.0) if t < 24 else 0.0, 0.0),
        )
        for f in args.freqs:
            dur = max(3.0 / f if f >= 0.1 else 2.0 / f, 8.0)
            await rec.segment_run(
                f"sine_{f:g}", dur, lambda t, o, f=f: (0.5 * math.sin(2 * math.pi * f * t), 0.0)
            )
        await rec.segment_run(
            "back",
            15.0,
            lambda t, o: (
                max(-2.0, min(2.0, 0.8 * (slot[0] - o[0]))),
                max(-2.0, min(2.0, 0.8 * (slot[1] - o[1]))),
            ),
        )
        await ap.land()
        end = time.monotonic() + 60
        while ap.snapshot().armed and time.monotonic() < end:
            await asyncio.sleep(0.5)
        task.cancel()
        out.mkdir(parents=True, exist_ok=True)
        with open(out / "host.csv", "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["wall", "x", "y", "z", "vx", "vy", "cmd_vx", "cmd_vy"])
            w.writerows(rec.rows)
        (out / "slot.txt").write_text(f"{slot[0]!r} {slot[1]!r}\n")
        with open(out / "segments.csv", "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["segment", "wall0", "wall1"])
            w.writerows(rec.segments)
    finally:
        ap.close()
        px4.stop()
        kept = px4.keep_ulogs(out)
        (out / "px4_out.log").write_bytes((px4.workdir / "out.log").read_bytes())
        px4.cleanup()
    print(f"recorded {out} ({', '.join(p.name for p in kept)})", flush=True)
    return out


# ----------------------------------------------------------------------------- analysis
def _load_csv(path: Path) -> dict[str, np.ndarray]:
    with open(path) as fh:
        r = csv.reader(fh)
        head = next(r)
        rows = list(r)
    return {h: np.array([row[i] for row in rows]) for i, h in enumerate(head)}


def analyse(out: Path) -> None:
    h = {k: v.astype(float) for k, v in _load_csv(out / "host.csv").items()}
    seg_raw = _load_csv(out / "segments.csv")
    segs = {
        s: (float(a), float(b))
        for s, a, b in zip(seg_raw["segment"], seg_raw["wall0"], seg_raw["wall1"], strict=True)
    }
    ulg = sorted(out.glob("*.ulg"), key=lambda p: p.stat().st_size)[-1]
    tr = read_track(ulg)
    # Host wall clock -> PX4 boot clock: the host receives each estimate `lat_tel` after PX4
    # computed it; cross-correlating the host's east velocity with the ULog's (NED y) gives
    # offset + lat_tel, the setpoint gives offset - lat_cmd. Their difference is the round trip.
    t_h = h["wall"]
    off_tel = _clock_offset(tr.est_t, tr.est[:, 3], t_h, h["vx"])
    ok = np.isfinite(tr.sp[:, 1]) if len(tr.sp) else np.zeros(0, bool)
    off_cmd = _clock_offset(tr.sp_t[ok], tr.sp[ok, 1], t_h, h["cmd_vx"]) if ok.any() else math.nan
    print(f"ULog {ulg.name}")
    print(
        f"clock: host wall - PX4 boot = {off_tel:.3f} s (via telemetry), {off_cmd:.3f} s "
        f"(via setpoint); round trip setpoint->PX4 + estimate->host = {off_tel - off_cmd:.3f} s"
    )
    off = off_cmd if math.isfinite(off_cmd) else off_tel

    def px4_t(name: str) -> tuple[float, float]:
        a, b = segs[name]
        return a - off, b - off

    def host_mask(name: str) -> np.ndarray:
        a, b = segs[name]
        return (t_h >= a) & (t_h <= b)

    hz = 20.0
    print("\nEstimate error (EKF2 local position minus SIH ground truth), per segment")
    print(
        f"{'segment':<10}{'bias N,E (m)':>16}{'std N,E (m)':>14}"
        + "".join(f"{f'{lo:g}-{hi:g} Hz':>12}" for lo, hi in BANDS)
        + f"{'true std':>10}{'est std':>9}"
    )
    for name in [s for s in segs if s == "hover" or s.startswith("hold_")]:
        a, b = px4_t(name)
        _, err, gt = estimate_error(tr, a + 2.0, b, hz)
        bias = err[:, 0:2].mean(axis=0)
        std = err[:, 0:2].std(axis=0)
        bands = []
        for lo, hi in BANDS:
            vals = [band_rms(*welch(err[:, k], hz), lo, hi) for k in (0, 1)]
            bands.append(math.hypot(*vals))
        gt_std = float(np.hypot(*gt[:, 0:2].std(axis=0)))
        est_std = float(np.hypot(*(gt[:, 0:2] + err[:, 0:2]).std(axis=0)))
        print(
            f"{name:<10}{bias[0]:>8.3f},{bias[1]:>6.3f}{std[0]:>7.3f},{std[1]:>6.3f}"
            + "".join(f"{v:>12.3f}" for v in bands)
            + f"{gt_std:>10.3f}{est_std:>9.3f}"
        )
    print("\nDisturbance c = dp/dt - v of the reported state (host view, 1 s windows), m/s")
    print(f"{'segment':<10}{'RMS':>7}" + "".join(f"{f'{lo:g}-{hi:g} Hz':>12}" for lo, hi in BANDS))
    for name in [s for s in segs if s == "hover" or s.startswith("hold_")]:
        m = host_mask(name) & (t_h >= segs[name][0] + (0.0 if name == "hover" else SKIP_S))
        grid = np.arange(t_h[m][0], t_h[m][-1], 1 / hz)
        n = int(hz)
        comp = []
        for ax in ("x", "y"):
            p_ = np.interp(grid, t_h[m], h[ax][m])
            v_ = np.convolve(np.interp(grid, t_h[m], h["v" + ax][m]), np.ones(n) / n, "valid")
            comp.append((p_[n - 1 :] - p_[: len(p_) - n + 1]) * hz / (n - 1) - v_)
        rms = float(np.sqrt(np.mean(comp[0] ** 2 + comp[1] ** 2)))
        bands = [math.hypot(*(band_rms(*welch(c_, hz), lo, hi) for c_ in comp)) for lo, hi in BANDS]
        print(f"{name:<10}{rms:>7.3f}" + "".join(f"{v:>12.3f}" for v in bands))
    print(
        f"\nSlot hold (host view: p_est - slot; truth from the ULog), radial RMS after {SKIP_S:g} s"
    )
    print(
        f"{'gain k':<10}{'est RMS (m)':>12}{'true RMS':>10}"
        + "".join(f"{f'est {lo:g}-{hi:g}':>13}" for lo, hi in BANDS)
    )
    slot = [float(v) for v in (out / "slot.txt").read_text().split()]
    for name in [s for s in segs if s.startswith("hold_")]:
        m = host_mask(name) & (t_h >= segs[name][0] + SKIP_S)
        ex, ey = h["x"][m] - slot[0], h["y"][m] - slot[1]
        tt = t_h[m]
        grid = np.arange(tt[0], tt[-1], 1 / hz)
        gx, gy = np.interp(grid, tt, ex), np.interp(grid, tt, ey)
        est_rms = float(np.sqrt(np.mean(gx**2 + gy**2)))
        a, b = px4_t(name)
        _, err, gt = estimate_error(tr, a + SKIP_S, b, hz)
        true_xy = gt[:, 0:2]
        true_rms = float(np.sqrt(np.mean(np.sum((true_xy - true_xy.mean(0)) ** 2, 1))))
        bands = [
            math.hypot(band_rms(*welch(gx, hz), lo, hi), band_rms(*welch(gy, hz), lo, hi))
            for lo, hi in BANDS
        ]
        print(
            f"{name[5:]:<10}{est_rms:>12.3f}{true_rms:>10.3f}"
            + "".join(f"{v:>13.3f}" for v in bands)
        )
    print("\nVelocity response v_est/v_cmd as the host sees it (east axis)")
    print(f"{'f (Hz)':<8}{'gain':>7}{'phase (deg)':>13}{'delay (s)':>11}{'PX4-internal delay':>20}")
    for name in [s for s in segs if s.startswith("sine_")]:
        f = float(name[5:])
        m = host_mask(name)
        tt = t_h[m] - t_h[m][0]
        c = sine_fit(tt, h["cmd_vx"][m], f)
        v = sine_fit(tt, h["vx"][m], f)
        g = v / c
        ph = math.degrees(math.atan2(g.imag, g.real))
        a, b = px4_t(name)
        mi = (tr.sp_t >= a) & (tr.sp_t <= b) & np.isfinite(tr.sp[:, 1])
        me = (tr.est_t >= a) & (tr.est_t <= b)
        gi = sine_fit(tr.est_t[me] - a, tr.est[me, 3], f) / sine_fit(
            tr.sp_t[mi] - a, tr.sp[mi, 1], f
        )
        phi = math.degrees(math.atan2(gi.imag, gi.real))
        print(
            f"{f:<8g}{abs(g):>7.3f}{ph:>13.1f}{-math.radians(ph) / (2 * math.pi * f):>11.3f}"
            f"{-math.radians(phi) / (2 * math.pi * f):>20.3f}"
        )
    m = host_mask("steps")
    if m.any():
        tt, v, c = t_h[m] - segs["steps"][0], h["vx"][m], h["cmd_vx"][m]
        print("\nSteps +-1 m/s (host view): time to 10/50/90 % of the change, overshoot")
        for t_step in (6.0, 12.0, 18.0):
            k0 = np.searchsorted(tt, t_step)
            v0 = float(np.mean(v[max(0, k0 - 10) : k0]))
            c1 = float(c[min(len(c) - 1, k0 + 5)])
            frac = (v[k0:] - v0) / (c1 - v0)
            ts = tt[k0:] - t_step
            w = ts < 5.0
            t10, t50, t90 = (
                float(ts[w][np.argmax(frac[w] >= q)]) if (frac[w] >= q).any() else math.nan
                for q in (0.1, 0.5, 0.9)
            )
            print(
                f"  step at {t_step:4.1f} s to {c1:+.1f}: t10 {t10:.2f} s, t50 {t50:.2f} s, "
                f"t90 {t90:.2f} s, overshoot {100 * (float(frac[w].max()) - 1):.0f} %"
            )


def _clock_offset(
    t_px4: np.ndarray, v_px4: np.ndarray, t_host: np.ndarray, v_host: np.ndarray
) -> float:
    """host wall time - PX4 boot time at which the two signals line up best."""
    guess = float(np.median(t_host)) - float(np.median(t_px4))
    # Coarse then fine search around the median difference (the logs cover the same flight).
    best = guess
    for width, hz in ((60.0, 5.0), (0.5, 100.0)):
        best = best + xcorr_lag(t_px4 + best, v_px4, t_host, v_host, width, hz)
    return best


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--px4", type=Path, help="the px4 binary")
    p.add_argument("--instance", type=int, default=70)
    p.add_argument("--api-local", type=int, default=14650)
    p.add_argument("--api-remote", type=int, default=14610)
    p.add_argument("--out", type=Path, default=Path("runs/px4-response"))
    p.add_argument("--hover-s", type=float, default=60.0)
    p.add_argument("--hold-s", type=float, default=50.0)
    p.add_argument(
        "--holds",
        nargs="*",
        default=["0.6", "1.67", "3", "1.67:1", "1.67:2", "3:1"],
        help="slot-hold segments: gain k (1/s), or k:w with the velocity-bias "
        "observer at bandwidth w (rad/s)",
    )
    p.add_argument("--freqs", type=float, nargs="*", default=[0.05, 0.1, 0.2, 0.4, 0.8, 1.5])
    p.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="PX4 parameter set before boot (e.g. EKF2_GYR_NOISE=0.1)",
    )
    p.add_argument("--analyse", type=Path, default=None, help="only analyse this recorded run")
    a = p.parse_args(argv)
    if a.analyse is not None:
        analyse(a.analyse)
        return 0
    if a.px4 is None:
        p.error("--px4 is required to fly")
    out = asyncio.run(fly(a, a.out))
    analyse(out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
