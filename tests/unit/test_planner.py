"""The node's mission planner (fcu/planner.py): plans in a worker process, the same bits as inline.

GIVEN a MissionPlanner with its worker (a real child process, ended by each test), WHEN requests are submitted,
THEN their paths come back equal to the inline plan (the paper's bit for bit; a 100-leg one to rounding: the
worker solves with one BLAS thread, this process with several), a ValueError comes back as its text, a worker
that dies is started again with what it was planning, and after MAX_RESTARTS the plans are made inline.
VehiclePlans hands the navigators' requests over and their paths back, dropping stale ones.
"""

from __future__ import annotations

import math
import os
import signal
import time

import numpy as np
import pytest

from fcu import planner as planner_module
from fcu.core.autopilot import Autopilot
from fcu.core.mission import LegKind, Mission, MissionLeg, MissionPath, PathSettings, PlanRequest
from fcu.core.modes import Arm, StartMission
from fcu.core.parameters import ParameterTable
from fcu.core.tick import TickInput
from fcu.planner import MissionPlanner, VehiclePlans
from quadrotor.params import load_vehicle
from quadrotor.rates import LoopRates
from quadrotor.scenario import PAPER_MISSION
from quadrotor.state import at_rest
from quadrotor.vec import Vec3

WAIT_S = 30.0  # the worker's start imports numpy and scipy: seconds on a loaded machine


def paper_request(serial: int = 1) -> PlanRequest:
    legs = tuple(MissionLeg(i, LegKind.WAYPOINT, p, yaw_rad=math.radians(y))
                 for i, (p, y) in enumerate(zip(PAPER_MISSION.waypoints_m, PAPER_MISSION.yaws_deg, strict=True)))
    return PlanRequest(serial, legs, Vec3(*PAPER_MISSION.waypoints_m[0]), 0.0, (0.0, 0.0, 0.0),
                       PathSettings(total_duration_s=PAPER_MISSION.duration_s))


def bad_request() -> PlanRequest:
    return PlanRequest(2, (MissionLeg(0, LegKind.WAYPOINT, (math.nan, 0.0, 1.0)),), Vec3(0.0, 0.0, 0.0), 0.0,
                       (0.0, 0.0, 0.0), PathSettings())


def wait_for(planner: MissionPlanner, count: int) -> list:
    done, end = [], time.monotonic() + WAIT_S
    while len(done) < count and time.monotonic() < end:
        done += planner.poll()
        time.sleep(0.005)
    assert len(done) == count, f"{len(done)} of {count} plans back within {WAIT_S} s"
    return done


def same_path(a: MissionPath, b: MissionPath) -> bool:
    times = [k * 0.01 - 1.0 for k in range(2800)]
    return a.passes == b.passes and a.duration_s == b.duration_s and all(a.sample(t) == b.sample(t) for t in times)


def gone(pid: int) -> bool:
    try:
        os.waitpid(pid, os.WNOHANG)
    except ChildProcessError:
        pass
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


@pytest.fixture
def planner():
    p = MissionPlanner().start()
    yield p
    pid = p.pid
    p.close()
    assert pid is None or gone(pid), "the worker outlived its planner"


def test_the_worker_plans_the_same_path_bit_for_bit_and_says_its_cpu(planner):
    request = paper_request()
    planner.submit(7, request)
    (done,) = wait_for(planner, 1)
    assert done.key == 7 and done.request == request and done.error is None and not done.inline
    assert same_path(done.path, request.plan())
    assert 0.0 < done.cpu_s < WAIT_S


def test_a_bad_request_comes_back_as_its_error_and_the_worker_goes_on(planner):
    planner.submit(0, bad_request())
    planner.submit(0, paper_request(3))
    failed, planned = wait_for(planner, 2)
    assert failed.path is None and "finite" in failed.error
    assert planned.error is None and planned.request.serial == 3


def test_a_killed_worker_is_started_again_with_what_it_was_planning(planner):
    planner.submit(0, paper_request())
    wait_for(planner, 1)  # up and planning
    first = planner.pid
    os.kill(first, signal.SIGKILL)
    deadline = time.monotonic() + 5.0
    while not gone(first) and time.monotonic() < deadline:
        time.sleep(0.01)
    planner.submit(0, paper_request(2))  # to a dead worker: the pipe is broken, now or at the poll
    (done,) = wait_for(planner, 1)
    assert done.request.serial == 2 and done.error is None
    assert planner.restarts == 1 and planner.pid not in (None, first)


def test_after_max_restarts_the_plans_are_made_inline(planner, monkeypatch):
    monkeypatch.setattr(planner_module, "MAX_RESTARTS", 0)
    first = planner.pid
    os.kill(first, signal.SIGKILL)
    deadline = time.monotonic() + 5.0
    while not gone(first) and time.monotonic() < deadline:
        time.sleep(0.01)
    planner.submit(0, paper_request())
    (done,) = wait_for(planner, 1)
    assert done.inline and done.error is None and planner.pid is None and not planner.use_worker


def test_inline_without_a_worker():
    p = MissionPlanner(worker=False).start()
    p.submit(1, paper_request())
    (done,) = p.poll()
    assert done.inline and same_path(done.path, paper_request().plan())
    assert p.pid is None


class _Served:
    """What VehiclePlans needs of a node's vehicle: its instance, autopilot and (no) MAVLink edge."""

    def __init__(self, instance: int) -> None:
        self.instance = instance
        self.edge = None
        rates = LoopRates()
        self.autopilot = Autopilot(load_vehicle(), ParameterTable.with_gains(), rates)
        legs = paper_request().legs
        self.autopilot.set_mission(Mission(legs, len(legs)))
        self.t_s = 0.0
        self.state = at_rest(Vec3(*PAPER_MISSION.waypoints_m[0]))

    def tick(self, requests=()) -> None:
        self.autopilot.tick(TickInput(self.state, self.t_s, True, True, tuple(requests)))
        self.t_s += 0.002


def test_vehicle_plans_hand_each_request_over_once_and_deliver_only_the_latest():
    # GIVEN two vehicles planned off the tick, each starting its mission
    vehicles = [_Served(0), _Served(1)]
    plans = VehiclePlans(MissionPlanner(worker=False), vehicles)
    plans.set_off_tick(True)
    for v in vehicles:
        v.tick([Arm()])
        v.tick([StartMission()])
    first = vehicles[1].autopilot.pending_plan
    assert first is not None and vehicles[0].autopilot.pending_plan is not None
    # WHEN vehicle 1's request is overtaken before the planner's answers are delivered
    plans.planner.submit(1, first)  # as if handed over at an earlier tick: it comes back after the new one
    vehicles[1].autopilot.set_current(2)
    for _ in range(5):  # to its next position tick
        vehicles[1].tick()
    assert vehicles[1].autopilot.pending_plan.serial > first.serial
    plans.service()  # hands the new requests over (inline: planned at once)
    plans.service()  # delivers them
    # THEN each vehicle gets its latest path, the overtaken one is dropped, nothing is asked again
    assert plans.delivered == 2 and plans.dropped == 1 and plans.failed == 0
    for v in vehicles:
        for _ in range(5):
            v.tick()
        assert v.autopilot.pending_plan is None and isinstance(v.autopilot.status.plan.source, MissionPath)
    plans.service()
    assert plans.delivered == 2 and not plans.planner.busy
    plans.set_off_tick(False)


def test_requests_and_paths_longer_than_the_pipe_go_through_in_pieces_without_waiting(monkeypatch):
    # GIVEN pipes of one page (4 KiB) and reads of that size: a 100-leg request (~10 KiB) and its path
    # (~200 KiB) take many writes and reads, over many polls
    monkeypatch.setattr(planner_module, "PIPE_BYTES", 4096)
    legs = tuple(MissionLeg(k, LegKind.WAYPOINT, (8.0 * (k % 10), 8.0 * (k // 10), 3.0)) for k in range(100))
    requests = [PlanRequest(serial, legs, Vec3(0.0, 0.0, 0.0), 0.0, (0.0, 0.0, 0.0),
                            PathSettings(total_duration_s=150.0)) for serial in (1, 2, 3)]
    p = MissionPlanner().start()
    try:
        for request in requests:
            p.submit(0, request)  # the pipe takes part of them: the rest waits in the planner's buffer
        assert p._outgoing, "the requests did not wait in the buffer: the test's pipe is too large"
        done = wait_for(p, 3)
    finally:
        pid = p.pid
        p.close()
    # THEN each comes back whole, in order: the plan made here to rounding (one BLAS thread there, several here:
    # an 800 x 800 solve's blocks add up in another order; the paper's 64 x 64 one is the same bits, above)
    assert [d.request.serial for d in done] == [1, 2, 3]
    for d in done:
        here = d.request.plan()
        assert d.path.passes == here.passes and d.path.duration_s == here.duration_s
        times = np.linspace(0.0, here.duration_s, 3001)
        there = np.array([np.concatenate([np.ravel(v) for v in d.path.sample(t)]) for t in times])
        expected = np.array([np.concatenate([np.ravel(v) for v in here.sample(t)]) for t in times])
        np.testing.assert_allclose(there, expected, rtol=1e-9, atol=1e-9)
    assert gone(pid)


def test_the_autopilot_starts_without_the_optimiser_and_the_worker_brings_it():
    # GIVEN a fresh interpreter importing the autopilot process's module, and the worker's start command
    import subprocess
    import sys

    from fcu.planner import _WORKER_START

    check = "import sys, fcu.__main__; print('scipy.optimize' in sys.modules)"
    started = subprocess.run([sys.executable, "-c", check], capture_output=True, text=True, timeout=60)
    # THEN the autopilot does not import scipy.optimize (0.6 s of its start: real time plans in the worker) ...
    assert started.returncode == 0 and started.stdout.strip() == "False", started.stderr
    # ... and the worker imports it before its first request
    assert "import scipy.optimize" in _WORKER_START.split("worker_main")[0]
