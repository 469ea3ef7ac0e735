"""NOT IN THE PAPER: the hybrid with an integral term in its position sliding surface (an ablation).

The question it answers: how much of PID's advantage in case (ii) is its integrator? The paper's
hybrid (``sliding_mode.HybridController``, Eq. 8-26) has S = e_dot + C e; inside its boundary layer
it is a critically damped PD, and the 10 % mass error leaves a steady bias. Here the position loop's
surface is

    S_I = e_dot + C e + K_I integral(e) dt          (not in the paper)

and everything else is the hybrid's, unchanged: its law (Eq. 20-23) with the feedback of S_I's
derivative, C e_dot + K_I e, the same boundary layer (Eq. 19) on S_I, the same attitude loop. Inside
the layer the closed loop is (s + C)(s^2 + C s + K_I) on the integral of e: the integral removes the
bias. It is flown by the studies only (compare's ablation), never by the autopilot, and it is not
one of the four controllers (``fcu.core.controllers.CONTROLLERS``).

Written once, through the hybrid's own law: a reference with velocity v_des + K_I I and acceleration
a_des + K_I e - C K_I I (I the integral of e) gives the hybrid S_I as its surface and exactly the
feedback C e_dot + K_I e, with no second copy of Eq. 20-23. The integral is clamped to
``integral_limit_m_s`` per axis as PID's is (anti-windup on the ground at lift-off).
"""

from __future__ import annotations

from dataclasses import dataclass

from fcu.core.controllers.base import AttitudeTarget
from fcu.core.controllers.gains import SlidingModeGains
from fcu.core.controllers.sliding_mode import HybridController
from fcu.core.trajectory import TrajectorySample
from quadrotor.config import spec
from quadrotor.state import VehicleState
from quadrotor.vec import Mat3, Vec3

NAME = "hybrid_integral"


@dataclass(frozen=True, kw_only=True)
class HybridIntegralGains(SlidingModeGains):
    """The hybrid's gains and the integral gain of its position surface (not in the paper)."""

    ki_position: float = spec(low=0.0, high=500.0, unit="1/s^2 (K_I of S_I, not in the paper)")
    integral_limit_m_s: float = spec(2.0, low=0.0, high=100.0, unit="m s (per-axis integral clamp, as PID's)")

    @classmethod
    def critically_damped(cls, hybrid: SlidingModeGains) -> HybridIntegralGains:
        """``hybrid``'s gains with K_I = C^2 / 4: the added pair s^2 + C s + K_I critically damped (a double pole
        at -C/2), the fastest integral action that adds no oscillation inside the layer."""
        values = {name: getattr(hybrid, name) for name in SlidingModeGains.__dataclass_fields__}
        return cls(**values, ki_position=0.25 * hybrid.c_position * hybrid.c_position)


class HybridIntegralController(HybridController):
    """NOT IN THE PAPER: the hybrid with S_I = e_dot + C e + K_I integral(e) in the position loop (module docstring)."""

    name = NAME
    gains: HybridIntegralGains

    def reset(self) -> None:
        super().reset()
        self._integral = Vec3(0.0, 0.0, 0.0)

    def _position_law(self, state: VehicleState, rotation: Mat3, ref: TrajectorySample, dt_s: float) -> AttitudeTarget:
        ops, g = self.ops, self.gains
        p = state.position_m
        e = Vec3(ref.position.x - p.x, ref.position.y - p.y, ref.position.z - p.z)
        lim = g.integral_limit_m_s
        i = Vec3(*(ops.clip(old + ei * dt_s, -lim, lim) for old, ei in zip(self._integral, e)))
        # Keep the last good integral where the error is not finite (a batch vehicle the guard rejects).
        ok = ops.all_finite(e.x, e.y, e.z)
        i = self._integral = Vec3(*(ops.select(ok, new, old) for new, old in zip(i, self._integral)))
        ki, c = g.ki_position, g.c_position
        v, a = ref.velocity, ref.acceleration
        # S_I = (v_des + K_I I - v) + C e: the hybrid's surface of this reference; its feedback C e_dot' plus
        # the shifted a_des' gives C e_dot + K_I e, the derivative of S_I's non-acceleration terms.
        shifted = ref._replace(
            velocity=Vec3(v.x + ki * i.x, v.y + ki * i.y, v.z + ki * i.z),
            acceleration=Vec3(a.x + ki * e.x - c * ki * i.x, a.y + ki * e.y - c * ki * i.y, a.z + ki * e.z - c * ki * i.z),
        )
        return super()._position_law(state, rotation, shifted, dt_s)
