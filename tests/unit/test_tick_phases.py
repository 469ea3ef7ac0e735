"""The lockstep tick's phases (bus.tick_phases) and bench loop's split of a tick from them."""

from __future__ import annotations

import time

import pytest

from bus.tick_phases import NO_PHASES, TickPhases
from gcs_tools.bench.speed import tick_breakdown
from sim.node import LOCKSTEP_PHASES as VEHICLE_PHASES


def _spin(seconds: float) -> None:
    ends = time.thread_time() + seconds
    while time.thread_time() < ends:
        pass


def test_a_phase_gets_the_cpu_time_spent_in_it_and_a_sleep_costs_none():
    # GIVEN phases of a tick
    phases = TickPhases(("work", "sleep"))
    # WHEN two ticks each spin 20 ms in one phase and sleep 50 ms in the other
    for _ in range(2):
        phases.start()
        _spin(0.02)
        phases.lap("work")
        time.sleep(0.05)
        phases.lap("sleep")
    phases.start()
    report = phases.report()
    # THEN the work phase has the spinning's CPU time, the sleep almost none, and the wall time both
    assert report["ticks"] == 3
    assert report["thread_cpu_s"]["work"] == pytest.approx(0.04, abs=0.01)
    assert report["thread_cpu_s"]["sleep"] < 0.01
    assert report["wall_s"] >= 0.14
    assert report["process_cpu_s"] >= 0.04


def test_an_unknown_phase_is_an_error_and_the_null_phases_measure_nothing():
    phases = TickPhases(("work",))
    phases.start()
    with pytest.raises(KeyError):
        phases.lap("wrok")
    # GIVEN phases not asked for: marks are free and a fresh one is the same null object
    NO_PHASES.start()
    NO_PHASES.lap("anything")
    assert NO_PHASES.fresh() is NO_PHASES


def test_the_split_of_a_tick_adds_up_to_the_tick():
    # GIVEN both processes' phases over 101 ticks (100 intervals of 200 us of wall time)
    ticks = 101
    us = 1e-6 * ticks  # a per-tick microsecond, as a total
    vehicle = {"ticks": ticks, "wall_s": 100 * 200e-6, "process_cpu_s": 100 * 80e-6,
               "thread_cpu_s": dict.fromkeys(VEHICLE_PHASES, 0.0) | {"encode": 3 * us, "put": 5 * us, "exchange": 2 * us,
                                                                     "decode": 2 * us, "physics": 20 * us, "node": 8 * us}}
    autopilot = {"ticks": ticks, "wall_s": 0.0, "process_cpu_s": 100 * 90e-6,
                 "thread_cpu_s": {"decode": 4 * us, "edge_in": 6 * us, "autopilot": 30 * us, "encode": 2 * us,
                                  "put": 5 * us, "edge_out": 8 * us}}
    # WHEN bench loop splits it
    split = tick_breakdown({"wall_s": 100 * 200e-6, "vehicle_phases": vehicle, "autopilot_phases": autopilot},
                           {"mean_us": 40.0, "cpu_us_per_round": 38.0})
    # THEN compute, encoding, transport (puts, receives, the other threads) and wake-up add up to the tick
    assert split["tick_us"] == pytest.approx(200.0)
    assert split["compute_us"] == pytest.approx(20 + 8 + 30 + 14)
    assert split["encode_decode_us"] == pytest.approx(3 + 2 + 4 + 2)
    assert split["transport_puts_us"] == pytest.approx(10.0)
    assert split["transport_receives_and_threads_us"] == pytest.approx(2 + (80 - 40) + (90 - 55))
    assert split["wake_up_us"] == pytest.approx(200 - 170)
    total = split["compute_us"] + split["encode_decode_us"] + split["transport_us"] + split["wake_up_us"] + split["rest_us"]
    assert total == pytest.approx(split["tick_us"])
    # and the bus against the same work is the tick over its compute
    assert split["bus_cost_ratio_same_work"] == pytest.approx(200.0 / 72.0)


def test_a_sample_of_the_ticks_is_scaled_to_all_of_them():
    # GIVEN phases measuring one tick in 3
    phases = TickPhases(("work", "rest"), every=3)
    # WHEN 9 ticks each spin 5 ms in one phase and nothing in the other
    for _ in range(9):
        phases.start()
        _spin(0.005)
        phases.lap("work")
        phases.lap("rest")
    phases.start()
    report = phases.report()
    # THEN 4 of the 10 starts were measured (0, 3, 6, 9), and the sums are the sample's scaled to every tick
    assert report["ticks"] == 10 and report["measured"] == 4 and report["every"] == 3
    assert report["thread_cpu_s"]["work"] == pytest.approx(10 / 4 * 3 * 0.005, abs=0.005)
    assert report["thread_cpu_s"]["rest"] < 0.002
    # the process CPU from the first start to the latest (9 intervals, measured over all of them here)
    assert report["process_cpu_s"] == pytest.approx(9 * 0.005, abs=0.01)
    with pytest.raises(KeyError):  # an unknown phase is an error on an unmeasured tick too
        phases.start()
        phases.lap("wrok")


def test_given_the_tick_numbers_both_sides_measure_the_same_ticks():
    # GIVEN the autopilot's phases started with the vehicle's tick numbers, its first state being tick 5
    phases = TickPhases(("work",), every=7)
    # WHEN ticks 5..20 arrive
    for tick in range(5, 21):
        phases.start(tick)
        phases.lap("work")
    # THEN the ticks measured are the vehicle's 7 and 14 (not the autopilot's own 1st and 8th)
    assert phases.measured == 2 and phases.ticks == 16
