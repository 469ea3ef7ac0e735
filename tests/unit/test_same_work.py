"""bench loop's baseline: the lockstep pair's per-vehicle code flown in one process (gcs_tools/bench/same_work.py)
flies the in-process runner's flight bit for bit, as the pair does (tests/blackbox/test_two_process.py), and so the
pair's (tests/blackbox/test_same_work_against_the_pair.py compares it with the pair's own trace)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from gcs_tools.bench.same_work import SAME_WORK_PHASES, same_work_flight
from gcs_tools.sitl.launcher import EmulatorOptions
from gcs_tools.studies.closed_loop import flight_setup, fly
from quadrotor.scenario import CASE_II
from sim.node import read_trace

SHORT_S = 2.0


def bench_options(tmp_path: Path, duration_s: float) -> EmulatorOptions:
    """The options bench loop gives its lockstep pair (gcs_tools/bench/speed.py lockstep_flight)."""
    return EmulatorOptions(lockstep=True, controller="hybrid", disturbance=CASE_II.name, duration_s=duration_s,
                           zenoh_base_port=17000, sim_args=("--stats", str(tmp_path / "sim.json")),
                           fcu_args=("--stats", str(tmp_path / "fcu.json"), "--lockstep-link", "local"),
                           log_dir=tmp_path, scripted="paper", gcs_base_port=0, api_base_port=0, state_dir=tmp_path)


def test_the_same_work_in_one_process_flies_the_in_process_flight_bit_for_bit(tmp_path: Path) -> None:
    # GIVEN the options bench loop flies its lockstep pair with (case ii: disturbance and parameter error, hybrid)
    options = bench_options(tmp_path, SHORT_S)
    # WHEN the vehicle node's and the autopilot's per-vehicle code fly it in this process, with a trace
    run = same_work_flight(options, trace_path=tmp_path / "trace.npz")
    # THEN every tick's state and rotor command, and the final state, are the in-process runner's, bit for bit
    ref = fly("hybrid", dataclasses.replace(flight_setup(CASE_II), duration_s=SHORT_S), record=True)
    ticks, final = read_trace(tmp_path / "trace.npz")
    assert run.ticks == len(ticks) == round(SHORT_S * 500)
    np.testing.assert_array_equal(ticks.position_m, ref.record.position_m)
    np.testing.assert_array_equal(ticks.rotor_speed_rad_s, ref.record.vector("rotor_speed_rad_s"))
    fs = ref.final_state
    for vector, expected in (("position_m", fs.position_m), ("velocity_m_s", fs.velocity_m_s),
                             ("attitude_wxyz", fs.attitude), ("body_rate_rad_s", fs.body_rate_rad_s)):
        np.testing.assert_array_equal(final.vector(vector)[0], np.array(expected), err_msg=vector)
    assert run.final_state == fs
    # AND the pair's state directory was not touched (the flight has its own), its ticks were measured
    assert not (tmp_path / "0").exists()
    assert run.phases["ticks"] == run.ticks - 1  # tick 0, the first answer, not counted (as lockstep_wall_s)
    assert set(run.phases["thread_cpu_s"]) == set(SAME_WORK_PHASES)
    assert run.phases["thread_cpu_s"]["autopilot"] > 0.0 and run.phases["thread_cpu_s"]["physics"] > 0.0
    # the process's CPU time has the loop thread's (the two clocks are read one after the other, microseconds apart)
    assert 0.0 < run.thread_cpu_s <= run.process_cpu_s + 1e-4


def test_a_vehicles_state_as_an_object_is_its_state_sample_decoded() -> None:
    # GIVEN a vehicle of the vehicle process in lockstep, on the benchmark's stand-in session, in flight
    from bus import wire
    from bus.session import VehicleKeys
    from gcs_tools.bench.edge import ScriptedSession
    from quadrotor.params import load_vehicle
    from quadrotor.state import at_rest
    from sim.dynamics import QuadrotorModel
    from sim.node import SimulatedVehicle, VehicleNodeSettings

    model = QuadrotorModel(load_vehicle())
    vehicle = SimulatedVehicle(model, model.initial_state(at_rest((1.0, 2.0, 0.0))), ScriptedSession(), VehicleKeys(0),
                               VehicleNodeSettings(lockstep=True, local_link=False))
    vehicle.take_rotor_sample(wire.RotorSample(0, 0.0, (700.0, 710.0, 720.0, 730.0), False))
    for _ in range(3):
        vehicle.advance()
    # WHEN its state is taken as an object and as the sample it puts
    # THEN they are the same, field by field (the hand-over in one process skips only the encoding)
    assert vehicle.state_sample() == wire.decode_state(vehicle.publish_state())
    assert vehicle.state_sample().seq == 3 and vehicle.state_sample().vehicle.position_m != (1.0, 2.0, 0.0)


def test_bench_loop_splits_the_same_works_tick_as_the_pairs() -> None:
    # GIVEN the same work's phases over 101 ticks (every tick measured) and its whole flight's wall time
    from gcs_tools.bench.speed import same_work_tick

    us = 1e-6 * 101
    phases = {"ticks": 101, "measured": 101, "every": 1, "wall_s": 100 * 80e-6, "process_cpu_s": 100 * 78e-6,
              "thread_cpu_s": {"accept": 2 * us, "edge_in": 6 * us, "autopilot": 30 * us, "encode": 1 * us,
                               "take": 3 * us, "edge_out": 9 * us, "node": 12 * us, "physics": 3 * us}}
    # WHEN bench loop splits it
    split = same_work_tick({"same_work_phases": phases, "same_work_wall_s": 0.9, "ticks": 12500})
    # THEN compute is the vehicle's and the autopilot's work, the hand-over apart, the tick the flight's average
    assert split["compute_us"] == pytest.approx(3 + 12 + 30 + 15)
    assert split["compute_edge_us"] == pytest.approx(15) and split["hand_over_us"] == pytest.approx(6)
    assert split["tick_wall_us"] == pytest.approx(72.0) and split["measured_tick_us"] == pytest.approx(80.0)
    assert same_work_tick({}) is None
