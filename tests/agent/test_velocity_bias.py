"""The velocity-bias observer: finds what the reported velocity misses, and nothing else."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agent.velocity_bias import VelocityBiasObserver


def fly(
    obs: VelocityBiasObserver,
    seconds: float,
    c: tuple[float, float],
    v_of_t=lambda t: (0.0, 0.0),
    hz: float = 20.0,
    jitter: float = 0.0,
    p0: tuple[float, float] = (0.0, 0.0),
    seed: int = 0,
) -> list[tuple[float, float]]:
    """Feed samples of a vehicle whose position moves at v(t) + c; returns the bias history."""
    rng = np.random.default_rng(seed)
    t, x, y = 0.0, *p0
    out = []
    while t < seconds:
        vx, vy = v_of_t(t)
        obs.update(t, x, y, vx, vy)
        out.append(obs.bias)
        dt = 1.0 / hz + (rng.uniform(-jitter, jitter) if jitter else 0.0)
        for k in range(10):  # the vehicle moves continuously between samples
            ux, uy = v_of_t(t + (k + 0.5) * dt / 10)
            x += (ux + c[0]) * dt / 10
            y += (uy + c[1]) * dt / 10
        t += dt
    return out


def test_a_constant_bias_is_found_within_a_few_time_constants() -> None:
    obs = VelocityBiasObserver(2.0, 1.0)
    hist = fly(obs, 6.0, (0.3, -0.2), v_of_t=lambda t: (math.sin(t), 0.5))
    bx, by = hist[-1]
    assert bx == pytest.approx(0.3, abs=0.01) and by == pytest.approx(-0.2, abs=0.01)
    # ... and not before the data say so: critically damped, no overshoot.
    assert max(b[0] for b in hist) <= 0.3 + 1e-3


def test_consistent_telemetry_gives_no_bias_even_with_jittered_samples() -> None:
    obs = VelocityBiasObserver(2.0, 1.0)
    hist = fly(
        obs, 30.0, (0.0, 0.0), v_of_t=lambda t: (2.0 * math.sin(0.7 * t), math.cos(t)), jitter=0.01
    )
    assert max(math.hypot(*b) for b in hist) < 0.02


def test_a_position_jump_is_not_turned_into_velocity() -> None:
    obs = VelocityBiasObserver(2.0, 1.0)
    fly(obs, 3.0, (0.0, 0.0))
    t0 = 3.0
    # An estimator reset moves the reported position 5 m at once, then the vehicle holds.
    for k in range(40):
        obs.update(t0 + 0.05 * k, 5.0, 0.0, 0.0, 0.0)
        assert math.hypot(*obs.bias) < 0.05
    assert obs.resets == 1


def test_a_telemetry_gap_re_anchors_the_observer() -> None:
    obs = VelocityBiasObserver(2.0, 1.0)
    obs.update(0.0, 0.0, 0.0, 0.0, 0.0)
    obs.update(5.0, 3.0, 0.0, 0.0, 0.0)  # 5 s later, 3 m away: not evidence of 0.6 m/s
    assert obs.bias == (0.0, 0.0) and obs.resets == 1


def test_the_correction_is_bounded() -> None:
    obs = VelocityBiasObserver(2.0, 0.5)
    hist = fly(obs, 20.0, (3.0, 0.0))
    assert max(math.hypot(*b) for b in hist) <= 0.5 + 1e-9


def test_old_and_repeated_samples_are_ignored() -> None:
    obs = VelocityBiasObserver(2.0, 1.0)
    fly(obs, 5.0, (0.2, 0.0))
    before = obs.bias
    obs.update(1.0, 100.0, 100.0, 0.0, 0.0)  # older than the last sample
    obs.update(math.nan, 0.0, 0.0, 0.0, 0.0)
    assert obs.bias == before


def test_off_means_no_correction() -> None:
    obs = VelocityBiasObserver(0.0, 1.0)
    assert not obs.enabled
    fly(obs, 5.0, (0.5, 0.5))
    assert obs.bias == (0.0, 0.0)


@pytest.mark.parametrize("bw, lim", [(-1.0, 1.0), (math.nan, 1.0), (1.0, -0.1), (1.0, math.inf)])
def test_bad_settings_are_refused(bw: float, lim: float) -> None:
    with pytest.raises(ValueError):
        VelocityBiasObserver(bw, lim)
