"""A lockstep autopilot's busy signal (fcu.node.BusySignal) and its BUSY sample (bus/wire.py).

GIVEN the signal's thread with a sender that records, WHEN the loop is in a read, at work for a short while, at
work for long, or stuck past the longest, THEN a BUSY goes out only while one piece of work lasts longer than the
period and not past the longest (the vehicle then waits on: sim/node.py; a frozen or stuck autopilot lets it go).
"""

from __future__ import annotations

import time

import pytest

from bus import wire
from fcu.node import BusySignal

PERIOD_S = 0.02


@pytest.fixture
def signal():
    sent: list[float] = []
    busy = BusySignal(lambda: sent.append(time.monotonic()), period_s=PERIOD_S, longest_s=0.3)
    yield busy, sent
    busy.close()


def test_nothing_is_sent_while_the_loop_reads_or_works_briefly(signal) -> None:
    busy, sent = signal
    busy.working_since = None  # in a read
    time.sleep(5 * PERIOD_S)
    for _ in range(10):  # short pieces of work, each well under the period
        busy.working_since = time.monotonic()
        time.sleep(PERIOD_S / 10)
        busy.working_since = None
    assert sent == [] and busy.sent == 0


def test_a_long_piece_of_work_is_said_every_period_until_the_longest(signal) -> None:
    busy, sent = signal
    began = time.monotonic()
    busy.working_since = began
    time.sleep(0.2)
    during = len(sent)
    assert during >= 3, f"{during} BUSY in 0.2 s of work at a {PERIOD_S} s period"
    assert all(t - began >= PERIOD_S for t in sent)
    time.sleep(0.35)  # past the longest (0.3 s): a loop stuck in a bug lets the vehicle go
    stopped = len(sent)
    time.sleep(0.1)
    assert len(sent) == stopped and all(t - began <= 0.3 + 2 * PERIOD_S for t in sent)


def test_a_busy_sample_is_told_from_a_command_by_its_kind() -> None:
    payload = wire.encode_busy(172, 0.344)
    assert wire.is_busy(payload) and wire.decode_busy(payload) == (172, 0.344)
    assert not wire.is_busy(wire.encode_rotors(172, 0.344, (1.0, 2.0, 3.0, 4.0)))
    with pytest.raises(wire.WireError):
        wire.decode_busy(wire.encode_rotors(172, 0.344, (1.0, 2.0, 3.0, 4.0)))
