"""The ablation that is not in the paper: the hybrid with an integral term in its position surface."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from fcu.core.controllers import CONTROLLERS, load_gains
from fcu.core.controllers.hybrid_integral import NAME, HybridIntegralController, HybridIntegralGains
from fcu.core.controllers.sliding_mode import HybridController
from gcs_tools.studies.closed_loop import FlightSetup, flight_setup, fly
from quadrotor.disturbance import NO_DISTURBANCE, Uncertainty
from quadrotor.params import load_vehicle
from quadrotor.scenario import CASE_I

VEHICLE = load_vehicle()


def setup(duration_s: float, uncertainty: Uncertainty | None = None) -> FlightSetup:
    s = dataclasses.replace(flight_setup(CASE_I), duration_s=duration_s)
    return dataclasses.replace(s, uncertainty=uncertainty or s.uncertainty, disturbance=NO_DISTURBANCE)


def test_it_is_not_one_of_the_paper_controllers():
    assert NAME not in CONTROLLERS and HybridIntegralController.name == NAME
    assert "NOT IN THE PAPER" in (HybridIntegralController.__doc__ or "")


def test_without_integral_gain_it_flies_the_hybrid_exactly():
    # GIVEN the shipped hybrid gains, and the same with K_I = 0
    hybrid = load_gains("hybrid")
    ablation = HybridIntegralGains(**dataclasses.asdict(hybrid), ki_position=0.0)
    # WHEN both fly the first 2 s of case (i)
    a = fly(HybridController(VEHICLE, hybrid), setup(2.0), vehicle=VEHICLE, record=True)
    b = fly(HybridIntegralController(VEHICLE, ablation), setup(2.0), vehicle=VEHICLE, record=True)
    # THEN the flights are the same to rounding (the integral shifts the reference by K_I x I = 0)
    np.testing.assert_allclose(a.record.position_m, b.record.position_m, atol=1e-12)
    np.testing.assert_allclose(a.record.position_surface, b.record.position_surface, atol=1e-12)


def test_the_integral_removes_the_bias_of_the_mass_error():
    # GIVEN the vehicle 10 % heavier than the controllers think, no disturbance, 12 s
    heavy = setup(12.0, Uncertainty(1.1, 1.1))
    hybrid = load_gains("hybrid")
    ablation = HybridIntegralGains.critically_damped(hybrid)
    # WHEN the hybrid and the ablation fly it
    a = fly(HybridController(VEHICLE, hybrid), heavy, vehicle=VEHICLE, record=True)
    b = fly(HybridIntegralController(VEHICLE, ablation), heavy, vehicle=VEHICLE, record=True)

    def z_bias(f) -> float:
        rec = f.record
        late = rec.t_s >= 8.0
        return float(np.mean(heavy.trajectory.sample_many(rec.t_s[late]).position[:, 2] - rec.position_m[late, 2]))

    # THEN the hybrid sags (a PD against the unknown weight: about 0.1 g / C^2) and the ablation much less
    c = hybrid.c_position
    assert z_bias(a) == pytest.approx(0.1 * VEHICLE.gravity_m_s2 / 1.1 / c**2, rel=0.5)
    assert abs(z_bias(b)) < 0.2 * abs(z_bias(a))
    assert ablation.ki_position == pytest.approx(c * c / 4.0)


def test_one_batch_flies_the_hybrid_and_its_ablation_as_each_alone():
    # GIVEN the hybrid flown alone, and with its ablation in one batch (the ablation's law with K_I = 0 for it)
    from gcs_tools.studies.conditions import nominal
    from gcs_tools.studies.montecarlo import ABLATION, ControllerSpec, batch_groups, fly_conditions
    from gcs_tools.studies.parallel import InProcess

    hybrid = ControllerSpec("hybrid")
    assert batch_groups([hybrid, ABLATION]) == [(hybrid, ABLATION)]
    alone = fly_conditions(nominal(), [hybrid], duration_s=1.5, executor=InProcess(), progress=False)
    together = fly_conditions(nominal(), [hybrid, ABLATION], duration_s=1.5, executor=InProcess(), progress=False)
    ablation_alone = fly_conditions(nominal(), [ABLATION], duration_s=1.5, executor=InProcess(), progress=False)
    # THEN the hybrid's figures are the same bit for bit, and so are the ablation's
    for name, flown in (("hybrid", alone), (NAME, ablation_alone)):
        a, b = flown.figures[name].metrics, together.figures[name].metrics
        for f in ("itae_m_s2", "max_error_m", "rotor_speed_max_rad_s", "body_rate_variation_rad_s"):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    assert not np.array_equal(together.figures["hybrid"].metrics.itae_m_s2, together.figures[NAME].metrics.itae_m_s2)
