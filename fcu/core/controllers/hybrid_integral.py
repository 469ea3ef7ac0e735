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
feedback C e_dot + K_I e, with no second copy of Eq. 20-23. Anti-windup: the error is integrated only
while S_I is inside the boundary layer (|S_I| <= phi per axis, where the law is the linear one), so the
reaching phase (the lift-off, 2.83 m off) winds nothing up, and the integral is clamped to
``integral_limit_m_s`` per axis as PID's is.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources

from fcu.core.controllers.base import AttitudeTarget
from fcu.core.controllers.gains import SlidingModeGains
from fcu.core.controllers.sliding_mode import HybridController
from fcu.core.trajectory import TrajectorySample
from quadrotor import config
from quadrotor.config import spec
from quadrotor.state import VehicleState
from quadrotor.vec import Mat3, Vec3

NAME = "hybrid_integral"
SHIPPED_GAINS_FILE = "hybrid_integral_gains.toml"  # next to this module: written by gcs_tools/studies/ablation.py


@dataclass(frozen=True, kw_only=True)
class HybridIntegralGains(SlidingModeGains):
    """The hybrid's gains and the integral gain of its position surface (not in the paper)."""

    ki_position: float = spec(low=0.0, high=500.0, unit="1/s^2 (K_I of S_I, not in the paper)")
    integral_limit_m_s: float = spec(2.0, low=0.0, high=100.0, unit="m s (per-axis integral clamp, as PID's)")

    @classmethod
    def shipped(cls, hybrid: SlidingModeGains) -> HybridIntegralGains:
        """The shipped ablation gains (``SHIPPED_GAINS_FILE``, K_I chosen by the tuner's objective), or, without
        that file, ``hybrid``'s gains with K_I = C^2 / 4."""
        with resources.as_file(resources.files("fcu.core.controllers") / SHIPPED_GAINS_FILE) as path:
            if not path.is_file():
                return cls.critically_damped(hybrid)
            return config.load(cls, path, table=NAME)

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
        ki, c = g.ki_position, g.c_position
        p, vel = state.position_m, state.velocity_m_s
        v, a = ref.velocity, ref.acceleration
        e = Vec3(ref.position.x - p.x, ref.position.y - p.y, ref.position.z - p.z)
        phi = self._layer_position.phi
        if phi is not None:  # no layer before the first update: nothing integrated yet
            # Conditional integration (anti-windup): only while S_I is inside the boundary layer, where the law is
            # the linear one; the reaching phase (the lift-off from 2.83 m off) winds nothing up.
            lim, old = g.integral_limit_m_s, self._integral
            e_dot = Vec3(v.x - vel.x, v.y - vel.y, v.z - vel.z)
            grown = []
            for k in range(3):
                s_k = e_dot[k] + c * e[k] + ki * old[k]
                step = ops.select(ops.fabs(s_k) <= phi[k], e[k] * dt_s, 0.0 * e[k])
                grown.append(ops.clip(old[k] + step, -lim, lim))
            # Keep the last good integral where the error is not finite (a batch vehicle the guard rejects).
            ok = ops.all_finite(e.x, e.y, e.z, *e_dot)
            self._integral = Vec3(*(ops.select(ok, new, prev) for new, prev in zip(grown, old)))
        i = self._integral
        # S_I = (v_des + K_I I - v) + C e: the hybrid's surface of this reference; its feedback C e_dot' plus
        # the shifted a_des' gives C e_dot + K_I e, the derivative of S_I's non-acceleration terms.
        shifted = ref._replace(
            velocity=Vec3(v.x + ki * i.x, v.y + ki * i.y, v.z + ki * i.z),
            acceleration=Vec3(a.x + ki * e.x - c * ki * i.x, a.y + ki * e.y - c * ki * i.y, a.z + ki * e.z - c * ki * i.z),
        )
        return super()._position_law(state, rotation, shifted, dt_s)
