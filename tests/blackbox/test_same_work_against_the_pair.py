"""bench loop's baseline against the real thing: the lockstep pair's per-vehicle code flown in one process
(gcs_tools/bench/same_work.py) flies the flight the two processes fly, bit for bit, compared with the pair's own
trace (every tick's state and the rotor command it applied, and the final state)."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest

from gcs_tools.bench.same_work import same_work_flight
from sim.node import TRACE_COLUMNS, read_trace

SHORT_S = 2.0


@pytest.mark.parametrize("link", ["local", "zenoh"])
def test_the_same_work_in_one_process_flies_the_lockstep_pairs_flight_bit_for_bit(emulator_factory, tmp_path: Path,
                                                                                   link: str) -> None:
    # GIVEN the vehicle (case ii: disturbance and parameter error) and the hybrid autopilot in lockstep, as bench loop
    # flies them (no MAVLink peers, the paper's reference from t = 0), with the vehicle's trace
    pair_trace, stats = tmp_path / "pair.npz", tmp_path / "sim.json"
    vehicle = emulator_factory(scripted="paper", mavlink=False, launch=False, lockstep=True, controller="hybrid",
                               disturbance="case-ii", duration_s=SHORT_S,
                               sim_args=("--trace", str(pair_trace), "--stats", str(stats)),
                               fcu_args=("--lockstep-link", link))
    emu = vehicle.process
    emu.start()
    deadline = time.monotonic() + 60.0
    for child in emu.children:
        if child.name == "sim":
            child.process.wait(max(deadline - time.monotonic(), 0.1))
    assert json.loads(stats.read_text())["ticks"] == round(SHORT_S * 500)
    # WHEN the same work is flown in this process from the pair's own command lines
    one_trace = tmp_path / "one.npz"
    run = same_work_flight(emu.options, trace_path=one_trace)
    # THEN every tick's state and applied rotor command, and the final state, are the pair's, bit for bit
    pair_ticks, pair_final = read_trace(pair_trace)
    one_ticks, one_final = read_trace(one_trace)
    assert run.ticks == len(one_ticks) == len(pair_ticks) == round(SHORT_S * 500)
    assert pair_ticks.columns == one_ticks.columns == TRACE_COLUMNS
    np.testing.assert_array_equal(one_ticks.rows, pair_ticks.rows)
    np.testing.assert_array_equal(one_final.rows, pair_final.rows)
    # AND the pair really flew (not a vehicle left at rest: the comparison would be empty)
    assert np.max(pair_ticks.position_m[:, 2]) - pair_ticks.position_m[0, 2] > 0.05
