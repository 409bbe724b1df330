"""report.md and metrics.json from an Analysis: the numbers, their conditions, the figures."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from report.results import NO_SLOTS, Analysis, RunMetrics

METRICS_SCHEMA = "duss-metrics/1"


def fmt(v: Any, unit: str = "", digits: int = 3) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.{digits}f}{(' ' + unit) if unit else ''}"
    return f"{v}{(' ' + unit) if unit else ''}"


def metrics_json(
    m: RunMetrics, source: str, px4: dict[str, RunMetrics] | None = None
) -> dict[str, Any]:
    out = {"schema": METRICS_SCHEMA, "source": source, **m.to_dict()}
    if px4:
        out["px4_ulog"] = {k: v.to_dict() for k, v in px4.items()}
    return out


def write_metrics_json(
    m: RunMetrics, path: Path, source: str, px4: dict[str, RunMetrics] | None = None
) -> None:
    path.write_text(
        json.dumps(metrics_json(m, source, px4), indent=2, sort_keys=False) + "\n", encoding="utf-8"
    )


NOT_IN_ULOG = "not in a ULog"


def _px4_section(an: Analysis) -> list[str]:
    """The flight scored again from PX4's own ULogs, and what a ULog alone cannot give."""
    if not an.px4 and not an.px4_notes:
        return []
    views = [
        ("agents' logs", an.metrics),
        ("PX4 ULog + agents' slots", an.px4.get("ulog_with_slots")),
        ("PX4 ULog alone", an.px4.get("ulog_only")),
    ]

    def settles(m: RunMetrics) -> str:
        return (
            ", ".join(
                fmt(s, digits=1) if s is not None else "not settled" for s in m.settling_times_s
            )
            or "n/a"
        )

    rows: list[tuple[str, Any]] = [
        ("steady formation error (m)", lambda m: fmt(m.steady_formation_error_m)),
        ("settling per formation command (s)", settles),
        ("oscillation edge RMS (m)", lambda m: fmt(m.oscillation_edge_rms_m)),
        ("velocity consensus error (m/s)", lambda m: fmt(m.velocity_consensus_error_mps)),
        ("goto target error (m)", lambda m: fmt(m.target_error_m)),
        ("minimum separation (m)", lambda m: fmt(m.min_separation_m, digits=2)),
        ("collision events", lambda m: str(m.collisions)),
        ("landed and disarmed", lambda m: fmt(m.all_landed_disarmed)),
        ("logged (s)", lambda m: fmt(m.duration_s, digits=1)),
    ]
    lines = [
        "",
        "## PX4's own logs (ULog)",
        "",
        "The run kept one PX4 ULog per vehicle (px4/vehicle-<id>/log/). They are scored "
        "again here: with the formation slots the agents logged (PX4's own position estimate "
        "against the slot each agent was given, on the agents' clock), and alone.",
        "",
        "| metric | " + " | ".join(name for name, _ in views) + " |",
        "|---|" + "---|" * len(views),
    ]
    for label, get in rows:
        cells = []
        for _, m in views:
            if m is None:
                cells.append("n/a")
            elif not m.formation_logged and label.split(" (")[0] in FORMATION_ROWS:
                cells.append(NOT_IN_ULOG)
            else:
                cells.append(get(m))
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "A ULog alone cannot give the formation error, settling times, oscillation "
        "over formation edges, velocity consensus or the goto target error: PX4 logs no "
        "formation slots or targets. Those need the agents' vehicle-<id>.csv logs; "
        "separation, collisions, landing and the trajectories come from either.",
    ]
    lines += [f"- {n}" for n in an.px4_notes]
    return lines


FORMATION_ROWS = frozenset(
    {
        "steady formation error",
        "settling per formation command",
        "oscillation edge RMS",
        "velocity consensus error",
        "goto target error",
    }
)


def render_markdown(an: Analysis, plots: dict[str, Path], source: str) -> str:
    m = an.metrics
    settles = (
        ", ".join(fmt(s, "s", 1) if s is not None else "not settled" for s in m.settling_times_s)
        or "n/a"
    )
    lines = [
        "# Flight report",
        "",
        f"Source: `{source}`; {len(m.vehicles)} vehicles {list(m.vehicles)}, "
        f"{m.duration_s:.1f} s logged, metrics on a {m.resample_hz:g} Hz common grid "
        "(definitions: docs/metrics.md in the DUSS repository).",
        "",
        "## Conditions",
        "",
        "| condition | value |",
        "|---|---|",
    ]
    for k, v in m.conditions.items():
        val = json.dumps(v, sort_keys=True) if isinstance(v, (dict, list)) else str(v)
        lines.append(f"| {k} | {val.replace('|', '/')} |")
    lines += [
        "",
        "## Metrics",
        "",
        "| metric | value |",
        "|---|---|",
        f"| steady formation error (RMS of e_F, settled parts) | "
        f"{fmt(m.steady_formation_error_m, 'm')} |",
        f"| steady formation error, rotation-aligned (Kabsch, diagnostic) | "
        f"{fmt(m.steady_formation_error_rot_m, 'm')} |",
        f"| settling time per formation command | {settles} |",
        f"| minimum separation (3-D) | {fmt(m.min_separation_m, 'm')}"
        f"{'' if m.min_separation_pair is None else f' (vehicles {m.min_separation_pair[0]}-{m.min_separation_pair[1]} at t={m.min_separation_t_s:.1f} s)'} |",
        f"| minimum separation, 1st percentile over time | {fmt(m.min_separation_p1_m, 'm')} |",
        f"| collision events (distance <= 3 m) | {m.collisions} |",
        f"| velocity consensus error (RMS, settled) | "
        f"{fmt(m.velocity_consensus_error_mps, 'm/s')} |",
        f"| oscillation: RMS of d_ij - d_ij* over formation edges | "
        f"{fmt(m.oscillation_edge_rms_m, 'm')} |",
        f"| oscillation: dominant frequency / amplitude of e_F | "
        f"{fmt(m.oscillation_freq_hz, 'Hz')} / {fmt(m.oscillation_amp_m, 'm')} |",
        f"| target error at the end of the last goto | {fmt(m.target_error_m, 'm')} |",
        f"| every vehicle landed and disarmed | {fmt(m.all_landed_disarmed)} |",
        *([] if m.formation_logged else ["", f"Formation metrics: {NO_SLOTS}."]),
        *_px4_section(an),
        "",
        "## Formation phases",
        "",
        "| # | start (s) | end (s) | formation | spacing (m) | threshold (m) | settling (s) "
        "| steady e_F (m) | Kabsch (m) | e_v (m/s) | edge RMS (m) | osc. (Hz / m) | max e_F (m) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for p in m.phases:
        lines.append(
            f"| {p.index} | {p.start_s:.1f} | {p.end_s:.1f} | {p.formation or '?'} | "
            f"{fmt(p.spacing_m, digits=1)} | {fmt(p.threshold_m, digits=2)} | "
            f"{fmt(p.settling_time_s, digits=1) if p.settling_time_s is not None else 'not settled'} | "
            f"{fmt(p.steady_error_m)} | {fmt(p.steady_error_rot_m)} | "
            f"{fmt(p.velocity_consensus_mps)} | {fmt(p.edge_rms_m)} | "
            f"{fmt(p.osc_freq_hz, digits=2)} / {fmt(p.osc_amp_m)} | {fmt(p.max_error_m)} |"
        )
    if not m.phases:
        lines.append("| - | no formation flight in these logs | | | | | | | | | | | |")
    if m.gotos:
        lines += [
            "",
            "## Gotos",
            "",
            "| start (s) | end (s) | target (x, y) | start distance (m) | error at end (m) |",
            "|---|---|---|---|---|",
        ]
        for g in m.gotos:
            lines.append(
                f"| {g.start_s:.1f} | {g.end_s:.1f} | ({g.target[0]:.1f}, "
                f"{g.target[1]:.1f}) | {g.start_distance_m:.1f} | {g.error_m:.2f} |"
            )
    if m.collision_events:
        lines += [
            "",
            "## Collision events",
            "",
            "| t (s) | vehicles | min distance (m) | duration (s) |",
            "|---|---|---|---|",
        ]
        for ev in m.collision_events:
            lines.append(
                f"| {ev.t_s:.1f} | {ev.vehicles[0]}-{ev.vehicles[1]} | "
                f"{ev.min_distance_m:.2f} | {ev.duration_s:.1f} |"
            )
    fails = [e for e in an.flight.events if e.kind == "failsafe"]
    if fails:
        lines += ["", "## Failsafes", "", "| t (s) | vehicle | detail |", "|---|---|---|"]
        for e in fails:
            lines.append(
                f"| {e.t:.1f} | {e.vehicle if e.vehicle is not None else 'swarm'} | "
                f"{e.detail.replace('|', '/')} |"
            )
    lines += [
        "",
        "## Per vehicle",
        "",
        "| vehicle | landed+disarmed | period p50/p99 (ms) | "
        "missed deadlines | log rate (Hz) | nbr age p50/p99 (s) | neighbours min/mean |",
        "|---|---|---|---|---|---|---|",
    ]
    for vid in m.vehicles:
        c, lk = m.control.get(vid, {}), m.link.get(vid, {})
        lines.append(
            f"| {vid} | {fmt(m.landed_disarmed.get(vid))} | "
            f"{fmt(c.get('period_p50_ms'), digits=1)} / {fmt(c.get('period_p99_ms'), digits=1)} | "
            f"{fmt(c.get('missed_deadlines'), digits=0)} | {fmt(c.get('log_rate_hz'), digits=1)} | "
            f"{fmt(lk.get('nbr_age_p50_s'), digits=2)} / {fmt(lk.get('nbr_age_p99_s'), digits=2)} | "
            f"{fmt(lk.get('neighbours_min'), digits=0)} / {fmt(lk.get('neighbours_mean'), digits=1)} |"
        )
    if m.notes:
        lines += ["", "## Notes", ""] + [f"- {n}" for n in m.notes]
    lines += ["", "## Figures", ""]
    titles = {
        "trajectories": "Trajectories (position consistency)",
        "velocities": "East and north velocities (velocity consistency)",
        "formation_error": "Formation error, formation changes marked",
        "min_separation": "Minimum separation with the 3 m line",
    }
    for name, path in plots.items():
        lines += [f"### {titles.get(name, name)}", "", f"![{name}]({path.name})", ""]
    return "\n".join(lines).rstrip() + "\n"
