"""Generate the committed fixture run tests/report/data/paper-3/ from a simulated flight.

A point-mass swarm (first-order velocity response, wind gusts, GPS noise, delayed commands)
flies the paper's procedure: take off, hover, form a line, triangle, line, goto, land. It logs
through flightlog exactly as an agent does (10 Hz here, to keep the fixture small), writes
events.csv and conditions.json, then records the report's numbers in metrics.json. The report
test recomputes them with `duss report` and expects the same numbers.

    .venv/bin/python -m tests.report.make_fixture [OUT_DIR]
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np

from flightlog import EventLogWriter, FlightLogWriter, vehicle_log_path
from report import score_run
from report.render import write_metrics_json

OUT = Path(__file__).parent / "data" / "paper-3"
SEED = 20261214
N = 3
DT = 0.01
LOG_RATE = 10.0
T_END = 100.0
ALT = 10.0
V_LIMIT = 3.0
TAU_V = 0.4
GPS_SIGMA = 0.05
GUST_SIGMA = 0.2
SPACING = 8.0
SHAPES = {
    "line": np.array([[-SPACING, 0.0], [0.0, 0.0], [SPACING, 0.0]]),
    "triangle": np.array(
        [
            [-SPACING / 2, -SPACING / (2 * np.sqrt(3))],
            [SPACING / 2, -SPACING / (2 * np.sqrt(3))],
            [0.0, SPACING / np.sqrt(3)],
        ]
    ),
}
# (time, command, argument)
SCHEDULE = [
    (2.0, "takeoff", None),
    (12.0, "formation", "line"),
    (32.0, "formation", "triangle"),
    (52.0, "formation", "line"),
    (67.0, "goto", (30.0, 20.0)),
    (88.0, "land", None),
]
CONDITIONS = {
    "vehicle_count": N,
    "formation_spacing_m": SPACING,
    "simulator": "point-mass swarm (tests/report/make_fixture.py), not SITL",
    "wind": f"Ornstein-Uhlenbeck gusts, sigma {GUST_SIGMA} m/s",
    "position_noise": f"gaussian, sigma {GPS_SIGMA} m per axis",
    "link_delay": "commands delayed uniform 0-0.3 s per vehicle; states exact",
    "link_loss": "none",
    "cvpf_params": {"k_p": 0.5, "k_c": 0.3, "v_limit": V_LIMIT},
    "potential_form": "linear repulsion below 5 m (fixture controller, not CVPF)",
}


def simulate(out: Path) -> None:
    rng = np.random.default_rng(SEED)
    home = np.array([[-10.0, 0.0], [0.0, 0.0], [10.0, 0.0]]) + rng.normal(0, 0.3, (N, 2))
    p = np.column_stack([home, np.zeros(N)])
    v = np.zeros((N, 3))
    gust = np.zeros((N, 2))
    delay = rng.uniform(0.0, 0.3, (len(SCHEDULE), N))
    state = ["idle"] * N
    armed = [False] * N
    in_air = [False] * N
    shape = [""] * N
    target: list[np.ndarray | None] = [None] * N
    applied = np.zeros((len(SCHEDULE), N), dtype=bool)
    phase = rng.uniform(0, 1.0 / LOG_RATE, N)
    next_log = phase.copy()
    u = np.zeros((N, 3))
    out.mkdir(parents=True, exist_ok=True)
    writers = [FlightLogWriter(vehicle_log_path(out, i + 1), vehicle=i + 1) for i in range(N)]
    events = EventLogWriter(out / "events.csv")
    for tc, kind, arg in SCHEDULE:
        detail = {
            "takeoff": f"takeoff altitude={ALT:g}",
            "land": "land",
            "formation": f"set_formation {arg} spacing={SPACING:g} heading=0",
            "goto": f"goto x={arg[0]:g} y={arg[1]:g} speed={V_LIMIT:g}" if kind == "goto" else "",
        }[kind]
        events.log(tc, "gcs", "formation" if kind == "formation" else "command", detail)
    for step in range(int(T_END / DT) + 1):
        t = step * DT
        for c, (tc, kind, arg) in enumerate(SCHEDULE):
            for i in range(N):
                if applied[c, i] or t < tc + delay[c, i]:
                    continue
                applied[c, i] = True
                if kind == "takeoff":
                    state[i], armed[i] = "taking_off", True
                    events.log(t, i + 1, "state", "idle->taking_off")
                elif kind == "formation":
                    if shape[i] == "":
                        target[i] = p[:, :2].mean(axis=0).copy()
                    shape[i] = str(arg)
                    events.log(t, i + 1, "state", f"{state[i]}->formation")
                    state[i] = "formation"
                elif kind == "goto":
                    target[i] = np.array(arg, dtype=float)
                elif kind == "land":
                    events.log(t, i + 1, "state", f"{state[i]}->landing")
                    state[i] = "landing"
        # control at 10 Hz per vehicle is close enough to continuous for a fixture
        for i in range(N):
            if state[i] == "taking_off":
                u[i] = [0.0, 0.0, np.clip(1.2 * (ALT - p[i, 2]), -2.5, 2.5)]
                if abs(p[i, 2] - ALT) < 0.3:
                    state[i] = "hovering"
                    events.log(t, i + 1, "state", "taking_off->hovering")
            elif state[i] == "hovering":
                u[i] = [0.0, 0.0, 1.0 * (ALT - p[i, 2])]
            elif state[i] == "formation":
                o = SHAPES[shape[i]]
                tgt = target[i] if target[i] is not None else np.zeros(2)
                cmd = 0.5 * (tgt + o[i] - p[i, :2])
                for j in range(N):
                    if j == i:
                        continue
                    cmd += 0.3 * ((p[j, :2] - o[j]) - (p[i, :2] - o[i])) / N
                    d = p[i, :2] - p[j, :2]
                    dist = float(np.hypot(*d))
                    if dist < 5.0:
                        cmd += 1.0 * (5.0 - dist) * d / max(dist, 1e-3)
                sp = float(np.hypot(*cmd))
                if sp > V_LIMIT:
                    cmd *= V_LIMIT / sp
                u[i] = [cmd[0], cmd[1], 1.0 * (ALT - p[i, 2])]
            elif state[i] == "landing":
                u[i] = [0.0, 0.0, -1.5 if p[i, 2] > 1.5 else -0.5]
                if p[i, 2] <= 0.02:
                    state[i], armed[i], in_air[i] = "landed", False, False
                    u[i] = 0.0
                    events.log(t, i + 1, "state", "landing->landed")
            else:
                u[i] = 0.0
        gust += -gust * DT / 5.0 + GUST_SIGMA * np.sqrt(2 * DT / 5.0) * rng.normal(size=(N, 2))
        flying = np.array([s not in ("idle", "landed") for s in state])
        v += (u - v) * DT / TAU_V
        v[:, :2] += np.where(flying[:, None], gust, 0.0) * DT / TAU_V
        v[~flying] = 0.0
        p += v * DT
        p[:, 2] = np.maximum(p[:, 2], 0.0)
        for i in range(N):
            in_air[i] = (flying[i] and p[i, 2] > 0.1) or (in_air[i] and state[i] == "landing")
            if t + 1e-9 < next_log[i]:
                continue
            next_log[i] += 1.0 / LOG_RATE
            noisy = p[i] + rng.normal(0, GPS_SIGMA, 3) * (1.0 if flying[i] else 0.2)
            form = state[i] == "formation"
            o = SHAPES[shape[i]][i] if shape[i] else None
            row = {
                "t": round(t, 3),
                "mode": {
                    "idle": "hold",
                    "taking_off": "takeoff",
                    "hovering": "hold",
                    "formation": "offboard",
                    "landing": "land",
                    "landed": "land",
                }[state[i]],
                "armed": armed[i],
                "in_air": in_air[i],
                "state": state[i],
                "x": round(noisy[0], 3),
                "y": round(noisy[1], 3),
                "z": round(noisy[2], 3),
                "vx": round(v[i, 0], 3),
                "vy": round(v[i, 1], 3),
                "vz": round(v[i, 2], 3),
                "cmd_vx": round(u[i, 0], 3),
                "cmd_vy": round(u[i, 1], 3),
                "cmd_vz": round(u[i, 2], 3),
                "slot_x": round(float(o[0]), 3) if form and o is not None else None,
                "slot_y": round(float(o[1]), 3) if form and o is not None else None,
                "formation": shape[i] if form else "",
                "spacing": SPACING if form else None,
                "target_x": round(float(target[i][0]), 3)
                if form and target[i] is not None
                else None,
                "target_y": round(float(target[i][1]), 3)
                if form and target[i] is not None
                else None,
                "neighbours": [j + 1 for j in range(N) if j != i] if flying[i] else [],
                "battery": round(1.0 - 0.004 * t, 3),
                "loop_period": round(1.0 / LOG_RATE + rng.normal(0, 0.002), 4),
                "missed_deadlines": 0,
                "nbr_age_max": round(rng.uniform(0.05, 0.35), 3),
            }
            writers[i].write(row)
    for w in writers:
        w.close()
    events.close()
    (out / "conditions.json").write_text(json.dumps(CONDITIONS, indent=2) + "\n")


def main(argv: list[str]) -> int:
    out = Path(argv[0]) if argv else OUT
    if out.exists():
        shutil.rmtree(out)
    simulate(out)
    m = score_run(out)
    write_metrics_json(m, out / "metrics.json", source="tests/report/data/paper-3")
    size = sum(f.stat().st_size for f in out.iterdir())
    print(
        f"wrote {out} ({size / 1024:.0f} KiB): steady e_F {m.steady_formation_error_m}, "
        f"settling {m.settling_times_s}, d_min {m.min_separation_m}, "
        f"target error {m.target_error_m}, landed {m.all_landed_disarmed}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
