"""``python -m gcs_tools bench edge``: the autopilot's per-tick CPU cost, MAVLink edge and core, in one process.

One vehicle's autopilot as the autopilot process runs it (:class:`fcu.node.VehicleAutopilot`'s ``answer``:
the vehicle's health, MAVLink input, the core's tick, MAVLink output with telemetry at PX4's default
rates, plus HIGHRES_IMU at 50 Hz as the script asks), against the vehicle model in the same process (no
bus: the publishers are stand-ins that keep what is put), while a scripted ground station speaks MAVLink
to it tick by tick: heartbeats at 1 Hz, a mission upload, arm, mission start, a message interval, a
message request, a speed change and a refused arm; the mission is flown and the vehicle returns. The
link is a stand-in too (:class:`ScriptedLinks`): what the edge sends is packed as
:class:`fcu.mavlink.link.UdpLinks` packs it and kept, not sent, so a run is repeatable frame for frame
(the node's wall clock made vehicle time: :func:`scripted_clock`; the benchmark runs on the real clocks).

The figures are the loop thread's CPU time per tick and phase, measured by the node's own marks
(bus.tick_phases, as ``bench loop --lockstep-only`` splits a lockstep tick): edge_in (the injected sensor
failures applied to the state), autopilot (the core's tick), edge_out (the work after the put: the vehicle's
health, MAVLink output, the next tick's MAVLink input), and the rotor command's encode + put between them; the
load average is printed beside them.
``--edge-profile N`` prints cProfile's top N functions of one more run.

tests/unit/test_edge_replay.py flies :func:`scripted_flight` and compares every frame sent and every
rotor command with the ones main's code produced before the edge's per-tick work was cut.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import os
import struct
import tempfile
import time
import types
import zlib
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from bus import wire
from bus.session import VehicleKeys
from bus.tick_phases import TickPhases
from fcu.mavlink.link import LinkStats, Received, pack_next
from quadrotor.state import at_rest

GCS_SYSTEM, GCS_COMPONENT = 255, 190
# The mission: take-off, three waypoints around home (east, north offsets [m], altitude above home [m]), land.
MISSION_LEGS_M = ((0.0, 0.0, 3.0), (6.0, 0.0, 3.0), (6.0, 6.0, 4.0), (0.0, 6.0, 3.0))


class ScriptedLinks:
    """What :class:`fcu.mavlink.edge.MavlinkEdge` uses of :class:`fcu.mavlink.link.UdpLinks`: messages to take
    are queued by the script (``deliver``); every message sent is packed as UdpLinks packs it
    (:func:`fcu.mavlink.link.pack_next`, the next sequence number) and handed to ``sink`` as (message, frame)."""

    def __init__(self, system_id: int = 1, component_id: int = 1,
                 sink: Callable[[Any, bytes], None] | None = None) -> None:
        self.system_id, self.component_id = system_id, component_id
        self.signing = None
        self.stats = LinkStats()
        self.has_peers = True
        self.sink = sink
        self._encoder = mavlink.MAVLink(None, system_id, component_id)
        self._inbox: deque[Received] = deque()
        self._gcs = mavlink.MAVLink(None, GCS_SYSTEM, GCS_COMPONENT)
        self._parser = mavlink.MAVLink(None)

    def deliver(self, message: Any) -> None:
        """``message`` from the ground station, as the link would parse it (header and all)."""
        frame = message.pack(self._gcs)
        self._inbox.append(Received(0, self._parser.parse_char(frame)))

    def take(self) -> Received | None:
        return self._inbox.popleft() if self._inbox else None

    def send(self, message: Any) -> None:
        frame = pack_next(message, self._encoder)
        self.stats.sent += 1
        if self.sink is not None:
            self.sink(message, frame)

    def newest_signing_timestamp(self) -> int:
        return 0


class _KeepingPublisher:
    """Keeps the latest payload put (the rotor command read back) and queues it for a subscriber of its key in the
    same scripted session (none in ``bench edge``; the vehicle's in ``bench loop``'s same work), sends nothing.
    Nobody matches it (:class:`bus.session.Matched` sees ``matching`` False: what is put only where somebody
    listens is not put)."""

    matching_status = types.SimpleNamespace(matching=False)

    def __init__(self, key: str = "", subscribers: dict | None = None) -> None:
        self.last: bytes | None = None
        self._key = key
        self._subscribers = subscribers if subscribers is not None else {}

    def put(self, payload: bytes) -> None:
        self.last = payload
        subscriber = self._subscribers.get(self._key)
        if subscriber is not None:
            subscriber.queue.append(payload)

    def declare_matching_listener(self, handler: Callable[[Any], None]) -> None:
        return None


class _Payload:
    def __init__(self, data: bytes) -> None:
        self._data = data

    def to_bytes(self) -> bytes:
        return self._data


class _Sample(types.SimpleNamespace):
    pass


class _QueueSubscriber:
    def __init__(self, key: str) -> None:
        self.key = key
        self.queue: deque[bytes] = deque()

    def try_recv(self) -> _Sample | None:
        return _Sample(payload=_Payload(self.queue.popleft()), key_expr=self.key) if self.queue else None

    def recv(self) -> _Sample:
        raise RuntimeError("the scripted session does not block")

    def undeclare(self) -> None:
        pass


class ScriptedSession:
    """A zenoh session's stand-in for :class:`fcu.node.VehicleAutopilot` (and :class:`sim.node.SimulatedVehicle`):
    puts are kept, not sent (``publishers[key].last``), and queued for a subscriber of the same key in this session;
    the script puts the vehicle's sensor samples where the node takes them (``subscribers[key].queue``)."""

    def __init__(self) -> None:
        self.publishers: dict[str, _KeepingPublisher] = {}
        self.subscribers: dict[str, _QueueSubscriber] = {}

    def declare_publisher(self, key: str, **_: Any) -> _KeepingPublisher:
        return self.publishers.setdefault(key, _KeepingPublisher(key, self.subscribers))

    def declare_subscriber(self, key: str, *_: Any, **__: Any) -> _QueueSubscriber:
        return self.subscribers.setdefault(key, _QueueSubscriber(key))


@contextlib.contextmanager
def scripted_clock(module: types.ModuleType, now: Callable[[], float], busy_s: float = 50e-6) -> Iterator[None]:
    """``module``'s ``time.monotonic()`` reads ``now()`` meanwhile, and its ``time.perf_counter()`` advances
    ``busy_s`` per call (its thread and process clocks are the real ones): the node's wall clock made vehicle
    time and its loop load a constant, so that wall-time pacing (heartbeats, repeated texts) and SYS_STATUS's
    load repeat from run to run."""
    real = module.time
    calls = [0]

    def perf_counter() -> float:
        calls[0] += 1
        return calls[0] * busy_s

    module.time = types.SimpleNamespace(monotonic=now, perf_counter=perf_counter,
                                        thread_time=time.thread_time, process_time=time.process_time)
    try:
        yield
    finally:
        module.time = real


@dataclass
class GroundStation:
    """The script: one message delivered per tick at most (so that the edge's CPU budget for input never
    splits a tick's messages differently from one run to the next), answering the mission protocol."""

    links: ScriptedLinks
    frame: Any  # quadrotor.geodesy.LocalFrame
    outbox: deque = field(default_factory=deque)
    _next_heartbeat_s: float = 0.0
    _done: set = field(default_factory=set)

    def items(self) -> list[Any]:
        out = []
        for seq, (east, north, up) in enumerate(MISSION_LEGS_M):
            point = self.frame.geodetic_from_enu((east, north, up))
            command = mavlink.MAV_CMD_NAV_TAKEOFF if seq == 0 else mavlink.MAV_CMD_NAV_WAYPOINT
            out.append(mavlink.MAVLink_mission_item_int_message(
                1, 1, seq, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, command, 0, 1, 0.0, 0.5, 0.0, float("nan"),
                round(point.lat_deg * 1e7), round(point.lon_deg * 1e7), up, mavlink.MAV_MISSION_TYPE_MISSION))
        seq = len(MISSION_LEGS_M)
        out.append(mavlink.MAVLink_mission_item_int_message(
            1, 1, seq, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, 1,
            0.0, 0.0, 0.0, 0.0, 0, 0, 0.0, mavlink.MAV_MISSION_TYPE_MISSION))
        return out

    def heard(self, message: Any) -> None:
        """What the autopilot sent: the mission protocol's requests are answered."""
        if message.get_type() == "MISSION_REQUEST_INT":
            self.outbox.append(self.items()[message.seq])

    def _once(self, name: str, t_s: float, at_s: float, make: Callable[[], Any]) -> None:
        if t_s >= at_s and name not in self._done:
            self._done.add(name)
            self.outbox.append(make())

    def tick(self, t_s: float) -> None:
        """Queue what is due at vehicle time ``t_s`` and deliver the oldest queued message."""
        if t_s >= self._next_heartbeat_s:
            self._next_heartbeat_s += 1.0
            self.outbox.appendleft(mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3))

        def long(command: int, *params: float) -> Callable[[], Any]:
            return lambda: mavlink.MAVLink_command_long_message(1, 1, command, 0, *params, *(0.0,) * (7 - len(params)))

        self._once("count", t_s, 0.5, lambda: mavlink.MAVLink_mission_count_message(
            1, 1, len(MISSION_LEGS_M) + 1, mavlink.MAV_MISSION_TYPE_MISSION))
        self._once("interval", t_s, 1.0, long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_HIGHRES_IMU,
                                              20_000))
        self._once("arm", t_s, 2.0, long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1))
        self._once("start", t_s, 2.5, long(mavlink.MAV_CMD_MISSION_START))
        self._once("home", t_s, 4.0, long(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION))
        self._once("speed", t_s, 8.0, long(mavlink.MAV_CMD_DO_CHANGE_SPEED, 1, 3.0, -1))
        self._once("refused", t_s, 9.0, long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 7))
        if self.outbox:
            self.links.deliver(self.outbox.popleft())


def _sensor_payload(k: int, t_s: float, state) -> bytes:
    """A deterministic battery, IMU and barometer sample (the vehicle process's own model is not the point)."""
    soc = max(0.0, 1.0 - t_s / 600.0)
    battery = (12.6 - 0.6 * (1.0 - soc), 8.0, 8.0 * t_s / 3.6, soc)
    return wire.encode_sensors(k, t_s, battery, (0.01 * t_s, 0.0, 9.80665), tuple(state.body_rate_rad_s),
                               state.position_m[2])


@dataclass
class FlightRun:
    ticks: int
    cpu_s: dict[str, float]  # loop-thread CPU per phase [s], summed over the ticks (bus.tick_phases)
    frames: int


def scripted_flight(seconds: float = 20.0, controller: str = "hybrid", *,
                    on_frame: Callable[[int, Any, bytes], None] | None = None,
                    on_rotors: Callable[[int, tuple], None] | None = None,
                    repeatable_wall_clock: bool = True, profile: Any = None) -> FlightRun:
    """Fly ``seconds`` of vehicle time: the scripted ground station, one VehicleAutopilot, the vehicle model.
    ``on_frame(tick, message, frame)`` sees every frame the edge sends, ``on_rotors(tick, speeds)`` every rotor
    command. ``repeatable_wall_clock``: the node's wall clock is vehicle time (else the real one).
    ``profile``: a cProfile.Profile enabled around the autopilot's ticks only."""
    import fcu.node
    from fcu.core.autopilot import Autopilot
    from fcu.core.parameters import ParameterTable
    from fcu.mavlink.edge import MavlinkEdge
    from fcu.node import LOCKSTEP_PHASES, AutopilotNodeSettings, VehicleAutopilot
    from quadrotor.geodesy import DEFAULT_ORIGIN, LocalFrame
    from quadrotor.params import load_vehicle
    from quadrotor.rates import LoopRates
    from sim.dynamics import QuadrotorModel

    vehicle = load_vehicle()
    rates = LoopRates(physics_hz=1000.0, attitude_hz=500.0, position_hz=100.0)
    frame = LocalFrame(DEFAULT_ORIGIN)
    tick = [0]
    gcs: list[GroundStation] = []
    frames = [0]

    def sink(message: Any, data: bytes) -> None:
        frames[0] += 1
        if on_frame is not None:
            on_frame(tick[0], message, data)
        gcs[0].heard(message)

    links = ScriptedLinks(1, 1, sink)
    gcs.append(GroundStation(links, frame))
    dt = rates.attitude_dt_s
    clock = contextlib.nullcontext() if not repeatable_wall_clock else \
        scripted_clock(fcu.node, lambda: 1000.0 + tick[0] * dt)
    with tempfile.TemporaryDirectory() as tmp, clock:
        params = ParameterTable.with_gains(None, controller)
        autopilot = Autopilot(vehicle, params, rates)
        edge = MavlinkEdge(links, autopilot, frame, state_dir=Path(tmp))
        session = ScriptedSession()
        keys = VehicleKeys(0)
        served = VehicleAutopilot(autopilot, edge, session, keys, AutopilotNodeSettings())
        sensors = session.subscribers[keys.sensors].queue
        rotors = session.publishers[keys.rotors]
        model = QuadrotorModel(vehicle)
        state = model.initial_state(at_rest((0.0, 0.0, 0.0)))
        phases = served.phases = TickPhases(LOCKSTEP_PHASES)  # as the node measures a lockstep tick (--stats)
        ticks = round(seconds / dt)
        try:
            for k in range(ticks):
                tick[0] = k
                t = k * dt
                gcs[0].tick(t)
                payload = wire.encode_state(k, t, state.vehicle, state.rotor_speed_rad_s, bool(state.on_ground), True)
                sample = served.accept(payload)
                if profile is not None:
                    profile.enable()
                phases.start()
                served.answer(sample)
                if profile is not None:
                    profile.disable()
                if k % rates.attitude_ticks_per_position == 0:  # sent after its tick's state, as the vehicle sends it
                    sensors.append(_sensor_payload(k, t, state.vehicle))
                command = wire.decode_rotors(rotors.last).rotor_speed_rad_s
                if on_rotors is not None:
                    on_rotors(k, command)
                state = model.advance(state, command, t, rates.physics_steps_per_attitude, rates.physics_dt_s)
        finally:
            served.close()
    cpu = phases.report()["thread_cpu_s"]
    return FlightRun(ticks, {"edge_in": cpu["edge_in"], "autopilot": cpu["autopilot"], "encode_put": cpu["encode"] +
                             cpu["put"], "edge_out": cpu["edge_out"]}, frames[0])


def frame_digest(tick: int, data: bytes) -> int:
    """A frame's CRC-32 with the tick it was sent in (the reference keeps these, not the frames)."""
    return zlib.crc32(struct.pack("<I", tick) + data)


def rotors_digest(speeds_by_tick: list[tuple]) -> str:
    h = hashlib.sha256()
    for speeds in speeds_by_tick:
        h.update(struct.pack("<4d", *speeds))
    return h.hexdigest()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``--edge-seconds`` and ``--edge-profile``; ``--repeat`` and ``--controller`` are bench's own."""
    parser.add_argument("--edge-seconds", type=float, default=20.0, help="edge: vehicle seconds flown per run")
    parser.add_argument("--edge-profile", type=int, default=0, metavar="N",
                        help="edge: also print cProfile's top N functions (by own time) of one more run")


def run(args: argparse.Namespace) -> int:
    args.seconds, args.profile = args.edge_seconds, args.edge_profile
    load = " ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"edge benchmark, controller {args.controller}: one VehicleAutopilot.answer per 2 ms tick, telemetry at "
          f"the default rates to a scripted ground station, {args.seconds:g} s of vehicle time per run; loadavg "
          f"{load} (2 cores)")
    runs = []
    for _ in range(max(1, args.repeat)):
        run_ = scripted_flight(args.seconds, args.controller, repeatable_wall_clock=False)
        runs.append(run_)
        per = {k: 1e6 * v / run_.ticks for k, v in run_.cpu_s.items()}
        print(f"  CPU per tick (loop thread): edge_in {per['edge_in']:.1f} us, autopilot {per['autopilot']:.1f} us, "
              f"edge_out {per['edge_out']:.1f} us (and the rotor command's encode + put {per['encode_put']:.1f} us); "
              f"{run_.frames} frames sent ({run_.frames / args.seconds:.0f} per vehicle second)")
    best = {k: min(1e6 * r.cpu_s[k] / r.ticks for r in runs) for k in runs[0].cpu_s}
    print(f"  lowest of {len(runs)}: edge_in {best['edge_in']:.1f} us, autopilot {best['autopilot']:.1f} us, "
          f"edge_out {best['edge_out']:.1f} us; loadavg at the end {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    if args.profile:
        import cProfile
        import pstats

        profile = cProfile.Profile()
        scripted_flight(args.seconds, args.controller, repeatable_wall_clock=False, profile=profile)
        pstats.Stats(profile).sort_stats("tottime").print_stats(args.profile)
    return 0
