"""The four figures of a flight report, as PNG files (matplotlib, Agg backend, no display)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from report.results import R_COLL_M, Analysis

PLOT_FILES = {
    "trajectories": "trajectories.png",
    "velocities": "velocities.png",
    "formation_error": "formation_error.png",
    "min_separation": "min_separation.png",
}


def _mark_phases(ax: plt.Axes, bounds: tuple[float, ...]) -> None:
    for n, b in enumerate(bounds):
        ax.axvline(b, color="0.5", ls="--", lw=0.8, label="formation command" if n == 0 else None)


MAX_LEGEND = 12  # more vehicles than this: no per-vehicle legend


def write_plots(an: Analysis, out_dir: Path, dpi: int = 90) -> dict[str, Path]:
    """Write the PNGs into out_dir; returns {name: path}."""
    s = an.series
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {k: out_dir / v for k, v in PLOT_FILES.items()}
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]

    # position consistency: east vs north, start and end marked (raw logs, full rate)
    fig, ax = plt.subplots(figsize=(6.5, 6))
    for n, vid in enumerate(s.ids):
        log = an.flight[vid]
        ok = np.isfinite(log["x"]) & np.isfinite(log["y"])
        if not ok.any():
            continue
        c = colours[n % len(colours)]
        ax.plot(
            log["x"][ok],
            log["y"][ok],
            color=c,
            lw=1.0,
            label=f"vehicle {vid}" if len(s.ids) <= MAX_LEGEND else "_nolegend_",
        )
        ax.plot(log["x"][ok][0], log["y"][ok][0], "o", color=c, ms=6)
        ax.plot(log["x"][ok][-1], log["y"][ok][-1], "s", color=c, ms=6)
    ax.plot([], [], "ko", label="start")
    ax.plot([], [], "ks", label="end")
    for g in an.metrics.gotos:
        ax.plot(*g.target, "k*", ms=10)
    ax.set_xlabel("east x (m)")
    ax.set_ylabel("north y (m)")
    ax.set_title("Trajectories (position consistency)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    fig.savefig(paths["trajectories"], dpi=dpi)
    plt.close(fig)

    # velocity consistency: east and north velocity of every vehicle over time
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for n, vid in enumerate(s.ids):
        log = an.flight[vid]
        c = colours[n % len(colours)]
        axes[0].plot(
            log.t,
            log["vx"],
            color=c,
            lw=0.9,
            label=f"vehicle {vid}" if len(s.ids) <= MAX_LEGEND else "_nolegend_",
        )
        axes[1].plot(log.t, log["vy"], color=c, lw=0.9)
    for ax, name in zip(axes, ("east velocity vx (m/s)", "north velocity vy (m/s)"), strict=True):
        _mark_phases(ax, s.boundaries)
        ax.set_ylabel(name)
        ax.grid(True, alpha=0.3)
    axes[0].set_title("Velocities (velocity consistency)")
    axes[0].legend(fontsize=8, loc="best")
    axes[1].set_xlabel("t (s)")
    fig.tight_layout()
    fig.savefig(paths["velocities"], dpi=dpi)
    plt.close(fig)

    # formation error with formation changes and settling thresholds
    fig, ax = plt.subplots(figsize=(9, 4))
    ax.plot(s.t, s.e_f, lw=1.0, label="e_F (translation-aligned)")
    ax.plot(s.t, s.e_f_rot, lw=0.8, alpha=0.7, label="e_F rotation-aligned (Kabsch)")
    _mark_phases(ax, s.boundaries)
    for n, g in enumerate(an.metrics.gotos):
        ax.axvline(
            g.start_s, color="tab:green", ls=":", lw=1.0, label="goto" if n == 0 else "_nolegend_"
        )
    for p in an.metrics.phases:
        if p.threshold_m is not None:
            ax.hlines(
                p.threshold_m,
                p.start_s,
                p.end_s,
                colors="tab:red",
                lw=0.8,
                label="settling threshold" if p.index == 0 else "_nolegend_",
            )
        if p.settling_time_s is not None and p.threshold_m is not None:
            ax.plot(p.start_s + p.settling_time_s, p.threshold_m, "v", color="tab:red")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("formation error (m)")
    ax.set_title("Formation error")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    fig.savefig(paths["formation_error"], dpi=dpi)
    plt.close(fig)

    # minimum separation over time with the collision radius
    fig, ax = plt.subplots(figsize=(9, 4))
    ax.plot(s.t, s.min_sep, lw=1.0, label="min pair distance (3-D)")
    ax.axhline(R_COLL_M, color="tab:red", lw=1.0, label=f"r_coll = {R_COLL_M:g} m")
    for c in an.metrics.collision_events:
        ax.plot(c.t_s, c.min_distance_m, "rx")
    _mark_phases(ax, s.boundaries)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("distance (m)")
    ax.set_ylim(bottom=0)
    ax.set_title("Minimum separation")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    fig.savefig(paths["min_separation"], dpi=dpi)
    plt.close(fig)
    return paths
