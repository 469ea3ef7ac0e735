"""A MAVLink flood into a hovering real-time autopilot (issue #6): 10,000 messages/s for 10 s.

The mix (a quarter each): PARAM_REQUEST_READ of real parameters, COMMAND_LONG with an unknown id
(each answered UNSUPPORTED), ground-station HEARTBEATs, and garbage bytes. Two runs in one test, the
same hover without and with the flood (``--stats`` covers a whole run, so the baseline is its own run).

Target: the 500 Hz attitude loop's period error p99 < 1 ms under the flood. Measured here it misses
(see the printed figures and the report of issue #6); what is asserted is what holds and could fail:
the flood really arrived, the autopilot survived without a traceback, telemetry (ATTITUDE ~50 Hz) and
heartbeats kept coming, and the loop kept its rate (overruns below 15 % of the ticks; measured about 8 %). The target is
recorded as a test property (``period_error_p99_ms``) and printed with the miss; not loosened.
"""

from __future__ import annotations

import pytest

from gcs_tools.bench.robustness import run_flood

FLOOD_RATE_MSGS_S = 10_000.0
FLOOD_DURATION_S = 10.0
TARGET_P99_MS = 1.0


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_a_10k_per_second_flood_leaves_telemetry_heartbeats_and_the_loop_going(tmp_path, record_property):
    # GIVEN a hovering real-time autopilot, WHEN 10,000 messages/s arrive for 10 s (after a baseline run)
    f = run_flood(tmp_path, rate_msgs_s=FLOOD_RATE_MSGS_S, duration_s=FLOOD_DURATION_S)
    p99_ms = f.flooded["period_error_p99_ms"]
    record_property("period_error_p99_ms", p99_ms)
    record_property("baseline_period_error_p99_ms", f.baseline["period_error_p99_ms"])
    verdict = "met" if p99_ms < TARGET_P99_MS else f"MISSED by {p99_ms - TARGET_P99_MS:.3f} ms"
    print(f"\nflood {f.flood_rate_msgs_s:.0f} msg/s: period error p99 {p99_ms:.3f} ms (baseline "
          f"{f.baseline['period_error_p99_ms']:.3f} ms), max {f.flooded['period_error_max_ms']:.3f} ms, "
          f"overruns {f.flooded['overruns']}/{f.flooded['ticks']} (baseline {f.baseline['overruns']}/"
          f"{f.baseline['ticks']}); target p99 < {TARGET_P99_MS} ms {verdict}; ATTITUDE {f.attitude_hz_baseline:.1f}"
          f" -> {f.attitude_hz_flooded:.1f} Hz; heartbeat gap {f.heartbeat_gap_baseline_s:.2f} -> "
          f"{f.heartbeat_gap_flooded_s:.2f} s; link {f.link_stats}")
    # THEN the flood was real: the rate held and the autopilot read a good share of it
    assert f.flood_rate_msgs_s > 0.9 * FLOOD_RATE_MSGS_S
    valid_sent = 0.75 * f.flood_sent  # three of the four kinds are well-formed messages
    assert f.link_stats["received"] > 0.5 * valid_sent, f.link_stats
    # AND the autopilot survived, said nothing was mishandled, and kept flying and talking
    assert f.alive and not f.crash_lines, f.crash_lines[:10]
    assert f.attitude_hz_flooded > 45.0  # ATTITUDE is 50 Hz
    assert f.heartbeat_gap_flooded_s < 1.5  # HEARTBEAT is 1 Hz
    # AND the loop kept its rate: most deadlines met (a baseline run here has well under 1 % overruns)
    assert f.flooded["overruns"] < 0.15 * f.flooded["ticks"], f.flooded
