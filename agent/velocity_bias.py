"""The part of the vehicle's motion that its autopilot's velocity estimate does not show.

An autopilot in offboard velocity mode makes its *estimated* velocity v follow the setpoint. If
that estimate is off by e(t) (an EKF tilt or heading error integrated into velocity, measured
on PX4 SIH at 0.2-0.3 m/s RMS, mostly below 0.13 Hz: docs/cvpf.md, "Real PX4"), the vehicle
really moves at v - e while its GNSS-fused position estimate p follows the real motion. Seen
in the swarm frame the vehicle then drifts at c = dp/dt - v although it "holds" the commanded
velocity, and the formation loop has to reject c like a wind it cannot see.

`VelocityBiasObserver` estimates c from the telemetry alone: a second-order observer of the
position with the reported velocity as its input,

    p_hat' = v + c_hat + l1 (p - p_hat),   c_hat' = l2 (p - p_hat),   l1 = 2 zeta w, l2 = w^2,

i.e. c_hat is the low-passed (bandwidth w) difference between how the position moves and what
the velocity says. The agent then sends v_cmd - c_hat (so the position moves at the command)
and uses v + c_hat as its own velocity (so neighbours extrapolate and match the real motion).
c does not depend on the command, so the correction is a feed-forward: it adds no loop.
A vehicle whose reported velocity matches its position (the built-in simulator) gets c_hat ~ 0.
"""

from __future__ import annotations

import math

#: Damping of the observer (critically damped: no overshoot of the estimate on a step in c).
ZETA = 1.0
#: A jump of the position estimate bigger than this (an EKF reset, a GNSS glitch) is not
#: motion: the observer re-anchors its position instead of turning the jump into velocity.
RESET_JUMP_M = 2.0
#: Samples further apart than this re-anchor the observer (telemetry gap).
MAX_GAP_S = 1.0


class VelocityBiasObserver:
    """Estimates c = dp/dt - v (planar, m/s) from position/velocity samples; see module doc."""

    def __init__(self, bandwidth_rad_s: float, limit_m_s: float) -> None:
        if not (math.isfinite(bandwidth_rad_s) and bandwidth_rad_s >= 0):
            raise ValueError(f"observer bandwidth must be >= 0 rad/s, got {bandwidth_rad_s}")
        if not (math.isfinite(limit_m_s) and limit_m_s >= 0):
            raise ValueError(f"observer limit must be >= 0 m/s, got {limit_m_s}")
        self.bandwidth = float(bandwidth_rad_s)
        self.limit = float(limit_m_s)
        self._t = math.nan
        self._px = self._py = 0.0
        self._vx = self._vy = 0.0  # reported velocity of the previous sample
        self._cx = self._cy = 0.0
        self.resets = 0

    @property
    def enabled(self) -> bool:
        return self.bandwidth > 0.0 and self.limit > 0.0

    @property
    def bias(self) -> tuple[float, float]:
        """c_hat (ENU m/s), clipped to the limit; (0, 0) when disabled or before data."""
        if not self.enabled:
            return 0.0, 0.0
        n = math.hypot(self._cx, self._cy)
        if n > self.limit:
            return self._cx * self.limit / n, self._cy * self.limit / n
        return self._cx, self._cy

    def update(self, t: float, x: float, y: float, vx: float, vy: float) -> None:
        """One telemetry sample taken at time t (s); repeated or older samples are ignored."""
        if not self.enabled or not all(map(math.isfinite, (t, x, y, vx, vy))):
            return
        if not math.isfinite(self._t):
            self._t, self._px, self._py, self._vx, self._vy = t, x, y, vx, vy
            return
        dt = t - self._t
        if dt <= 0.0:
            return
        self._t = t
        # Between two samples the vehicle moved at about the mean of their velocities.
        mvx, mvy = 0.5 * (vx + self._vx), 0.5 * (vy + self._vy)
        self._vx, self._vy = vx, vy
        rx = x - (self._px + dt * (mvx + self._cx))
        ry = y - (self._py + dt * (mvy + self._cy))
        if dt > MAX_GAP_S or math.hypot(rx, ry) > RESET_JUMP_M:
            self._px, self._py = x, y
            self.resets += 1
            return
        w = self.bandwidth
        # Predict to the new sample, then correct with the residual r (gains l1, l2 per second;
        # the step is capped so a long sample interval cannot make the update unstable).
        h = min(dt, 0.5 / w)
        l1, l2 = 2.0 * ZETA * w, w * w
        self._px += dt * (mvx + self._cx) + h * l1 * rx
        self._py += dt * (mvy + self._cy) + h * l1 * ry
        self._cx += h * l2 * rx
        self._cy += h * l2 * ry
        # Keep the integrator inside twice the limit: a long disagreement must not wind up.
        n = math.hypot(self._cx, self._cy)
        if n > 2.0 * self.limit > 0.0:
            self._cx, self._cy = self._cx * 2.0 * self.limit / n, self._cy * 2.0 * self.limit / n
