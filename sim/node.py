"""The vehicle process: owns the models and the clock of the physics, talks to the autopilots over zenoh.

One process steps one vehicle or several (``python -m sim --vehicles 0-7``): each a
:class:`SimulatedVehicle` with its own model, keys (``quad/<i>/...``), battery, sensors and rotor
watchdog; the :class:`VehicleNode` ticks them all on one clock. Each tick (one autopilot period)
it publishes every vehicle's state, takes the rotor commands, and advances each vehicle's physics
by ``physics_steps_per_attitude`` steps:

- real time: ticks on one deadline scheduler; the latest command received is applied.
- lockstep: the vehicles wait for the commands that answer this tick's states, then advance
  together; unpaced, or paced at ``speed`` times real time. Before every autopilot has answered
  once they wait (at t = 0); a vehicle whose autopilot stops answering is no longer waited for
  (the others go on) and takes whatever commands come; its rotor watchdog stops the rotors after
  ``command_timeout_s`` of vehicle time. With no autopilot answering the fleet free-runs at
  ``max(speed, 1)`` times real time.

  On one host the tick's state and command go over a local link (bus/local_link.py, a unix socket)
  once the vehicle's autopilot has asked for it over zenoh; zenoh stays the fallback.

Each vehicle is stepped on the float backend: for the fleets one machine runs in real time (up to
a few tens) that is cheaper per vehicle than one numpy step of all of them (measured: 22 us per
vehicle in flight against 360 us for N = 8, 380 us for N = 32), and it keeps every vehicle's flight
the in-process runner's, bit for bit.

The samples go by two routes (bus/session.py): per vehicle (``quad/<i>/state``, ``quad/<i>/rotors``) to a
single-vehicle autopilot, and batched (``quad/fleet/<p>/states``, ``.../rotors``, ``.../sensors``, ``p`` the first
instance) to autopilot processes of several vehicles: one sample per direction per process pair per tick. Each
sample is put only on a route somebody listens to; a vehicle's commands are taken from both.

Besides the state it publishes, every ``sensor_period_ticks``, the battery (sim/battery.py,
drained by the actual rotor speeds) and the sensors (sim/sensors.py: specific force, gyroscope,
barometer with seeded noise), and it applies the motor failures the autopilot injects
(sim/failures.py). None of these feeds back into the dynamics but the motor failures.

A tick's order: the state sent; then what needs no command (:meth:`SimulatedVehicle.before_command`: the
battery and sensors of a sensor tick, sent after the state; the disturbance and failure samples taken), while
the autopilot decides; then the command taken and the step (:meth:`SimulatedVehicle.advance`).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bus import wire
from bus.local_link import LinkLostError, LocalLinkServer, announce
from bus.process import YOUNG_COLLECTIONS, realtime_scheduling, set_log_vehicle
from bus.session import FleetKeys, Matched, Receiver, VehicleKeys
from bus.tick_phases import NO_PHASES, SharesPhases
from bus.timing import IDLE_MARGIN_S, DeadlineScheduler, Pacer, run_idle
from quadrotor.disturbance import Disturbance
from quadrotor.flight_sample import STATE_COLUMNS, VECTORS, FlightTable
from quadrotor.rates import LoopRates
from sim.battery import BatteryModel
from sim.dynamics import QuadrotorModel, SimState
from sim.failsafe import RotorWatchdog
from sim.failures import MotorFailures
from sim.sensors import Sensors

log = logging.getLogger("sim")

# The trace (--trace FILE.npz): per tick, before the step, the state and the rotor speeds applied; named
# columns of the flight sample schema (read it with read_trace). "final" is the state after the last step.
TRACE_COLUMNS = (*STATE_COLUMNS, *VECTORS["rotor_speed_rad_s"])
# A lockstep tick's phases on the vehicle's loop thread (bus.tick_phases): "exchange" is the wait for the answer,
# the autopilot's whole tick and the transport both ways inside it; "before_command" is the vehicle's work while the
# autopilot decides (SimulatedVehicle.before_command: battery, sensors, the samples that change the model), off the
# tick's critical path; "node" the rest of its work (the command taken, applied, the state's bookkeeping), on it.
LOCKSTEP_PHASES = ("encode", "put", "before_command", "exchange", "decode", "physics", "node", "pace")
ACCEPT_TICKS = 500  # ticks a vehicle looks for the connection of an autopilot that asked for its local link


@dataclass(frozen=True)
class VehicleNodeSettings:
    rates: LoopRates = LoopRates()
    lockstep: bool = False
    speed: float = 0.0  # lockstep pace, times real time; 0 = as fast as possible
    command_timeout_s: float = 0.05  # vehicle time without a rotor command before the rotors stop
    lockstep_wait_s: float = 0.5  # wall time a lockstep tick waits for its command before free-running
    duration_s: float | None = None  # stop at this vehicle time
    sensor_period_ticks: int = 5  # battery and sensors published every this many ticks (100 Hz at 500 Hz)
    local_link: bool = True  # lockstep: offer the autopilot the hand-over on a unix socket (bus/local_link.py)


def _local_link() -> LocalLinkServer | None:
    try:
        return LocalLinkServer()
    except OSError as exc:  # no abstract unix sockets here (not Linux): zenoh only
        log.warning("no local lockstep link (%s): zenoh only", exc)
        return None


class SimulatedVehicle:
    """One vehicle of the process: its model and state, battery, sensors, failures, rotor watchdog and keys."""

    def __init__(self, model: QuadrotorModel, start: SimState, session, keys: VehicleKeys,
                 settings: VehicleNodeSettings, *, battery: BatteryModel | None = None,
                 sensors: Sensors | None = None, trace_path: Path | None = None) -> None:
        self.model = model
        self.battery = battery
        self.battery_state = battery.initial_state() if battery is not None else None
        self.sensors = sensors
        self.failures = MotorFailures()
        self._shaft_energy_j = 0.0  # rotor shaft energy since the battery's last step
        self.state = start
        self.settings = settings
        self.keys = keys
        self.instance = keys.instance
        self._state_pub = session.declare_publisher(keys.state, express=True)
        self._state_matched = Matched(self._state_pub)  # a single-vehicle autopilot of this vehicle listens
        self._rotors = Receiver(session, keys.rotors)
        self._disturbances = Receiver(session, keys.disturbance)
        self._failure_commands = Receiver(session, keys.failure)
        self._busy = Receiver(session, keys.busy, capacity=16) if settings.lockstep else None
        self._busy_seq = -1  # the latest state a BUSY said the autopilot took (bus/wire.py)
        self._busy_at = -math.inf  # monotonic time it came
        self.busy_waits = 0  # lockstep ticks waited for past lockstep_wait_s, the autopilot saying it was busy
        self._sensor_pub = session.declare_publisher(keys.sensors) if sensors is not None else None
        self._sensor_matched = Matched(self._sensor_pub) if sensors is not None else None
        self.sensor_payload: bytes | None = None  # this tick's sensor sample, for the node's batch
        self._stepped_from: object | None = None  # the vehicle state before the latest step, until before_command
        self.commanded_seq = -1  # the tick the latest command accepted answered
        self.states_put = 0  # state samples put on its own key (while a single-vehicle autopilot listens)
        self.watchdog = RotorWatchdog(settings.command_timeout_s)
        self.tick = 0
        self._tick_dt_s = settings.rates.attitude_dt_s  # time_s is read a few times a tick
        self.rejected = 0
        self.command_losses = 0  # times the rotor watchdog stopped the rotors (no command for command_timeout_s)
        self.trace_path = trace_path  # write the state at every tick here (npz, TRACE_COLUMNS) on exit
        self._trace: list[tuple] = []
        self.phases = NO_PHASES  # the node's (bus.tick_phases), when measured
        self.seen = False  # lockstep: its autopilot has answered once
        self.present = False  # lockstep: its autopilot answers the ticks (waited for)
        # Lockstep: the tick's state and command on a local unix socket once the autopilot connects (zenoh stays
        # the discovery and the fallback); _on_link: this tick's state went on it, its answer comes on it.
        self.link = _local_link() if settings.lockstep and settings.local_link else None
        self._link_offer = announce(session, keys.local_link, self.link, self._link_asked) if self.link else None
        self._accept_ticks = 0  # an autopilot asked for the link: look for its connection for this many more ticks
        self._on_link = False
        self._state_payload = b""
        self.link_ticks = 0  # states handed over on the local link

    @property
    def time_s(self) -> float:
        return self.tick * self._tick_dt_s

    def close(self) -> None:
        """Wake a blocked read at once; the receivers take nothing more."""
        self._rotors.close()
        if self.link is not None:
            self.link.close()
        self._disturbances.close()
        self._failure_commands.close()

    @property
    def single_route(self) -> bool:
        """Its autopilot is a single-vehicle one (on ``quad/<i>/...``), not an autopilot process of several."""
        return self._state_matched.matching

    def state_sample(self) -> wire.StateSample:
        """This tick's state as :meth:`publish_state` encodes it, as an object (the same work without the bus in
        one process, gcs_tools/bench/same_work.py)."""
        st = self.state
        return wire.StateSample(self.tick, self.time_s, st.vehicle, st.rotor_speed_rad_s, bool(st.on_ground),
                                self.settings.lockstep, self.failures.any)

    def publish_state(self) -> bytes:
        """This tick's state sample: on the local link once its autopilot is connected there, else put on
        ``quad/<i>/state`` if somebody listens there; returned for the batch."""
        st = self.state
        payload = wire.encode_state(self.tick, self.time_s, st.vehicle, st.rotor_speed_rad_s, bool(st.on_ground),
                                    self.settings.lockstep, self.failures.any)
        self.phases.lap("encode")
        self._state_payload = payload
        self._on_link = self.link is not None and self._send_on_link(payload)
        if self._on_link:
            self.link_ticks += 1
            self.phases.lap("put")
        elif self._state_matched.matching:
            self._state_pub.put(payload)
            self.states_put += 1
            self.phases.lap("put")
        return payload

    def _send_on_link(self, payload: bytes) -> bool:
        """The state on the local link, if an autopilot is (or has just) connected to it."""
        link = self.link
        if not link.connected:  # looked for only once asked (an accept that finds none costs 1-6 us)
            if self._accept_ticks <= 0:
                return False
            self._accept_ticks -= 1
            if not link.accept():
                return False
            self._accept_ticks = 0
            log.info("autopilot connected on the local link %s at t = %.3f s: lockstep hand-over on it (%s)",
                     link.name, self.time_s, "in its shared-memory rings" if link.rings else "on its socket")
        try:
            link.send(payload)
            return True
        except LinkLostError as exc:
            self._link_lost(exc)
            return False

    def _link_asked(self) -> None:
        """An autopilot read the link's offer (a zenoh thread): it connects next."""
        self._accept_ticks = ACCEPT_TICKS

    def _link_lost(self, exc: LinkLostError) -> None:
        self._on_link = False
        log.warning("local link to the autopilot lost (%s) at t = %.3f s: zenoh from now on", exc, self.time_s)

    def _recv_command(self, timeout_s: float) -> bytes | None:
        """The next command: on the link if this tick's state went on it (if the link is lost, the state again on
        zenoh and the answer from there), else on zenoh."""
        if self._on_link:
            try:
                return self.link.recv(timeout_s)
            except LinkLostError as exc:
                self._link_lost(exc)
                self._state_pub.put(self._state_payload)
        return self._rotors.recv(timeout_s)

    def await_command(self, seq: int, timeout_s: float, stop: threading.Event) -> bool:
        """Wait for the command answering tick ``seq`` (older answers are taken and superseded), up to
        ``timeout_s`` of wall time from the start or from the autopilot's latest BUSY about this tick."""
        set_log_vehicle(self.instance)
        started = time.monotonic()
        deadline, extended = started + timeout_s, False
        while not stop.is_set():
            payload = self._recv_command(max(deadline - time.monotonic(), 0.0))
            self.phases.lap("exchange")
            if payload is None:
                busy_until = self.busy_until(seq)
                if busy_until is None:
                    self.note_busy_wait(seq, started, extended, answered=False)
                    return False
                deadline, extended = busy_until, True
                continue
            sample = self.take_command(payload)
            self.phases.lap("decode")
            if sample is not None and sample.seq == seq:
                self.note_busy_wait(seq, started, extended, answered=True)
                return True
            if sample is None and wire.is_busy(payload):
                self._busy_seen(payload)
        return False

    def busy_until(self, seq: int) -> float | None:
        """A wait for tick ``seq`` that reached its deadline: the new deadline (``lockstep_wait_s`` after the
        latest BUSY about this tick or the one before) if the autopilot said it was still at work, else None."""
        while self._busy is not None and (payload := self._busy.try_recv()) is not None:  # the local link's come
            self._busy_seen(payload)  # with the commands
        until = self._busy_at + self.settings.lockstep_wait_s
        return until if self._busy_seq >= seq - 1 and until > time.monotonic() else None

    def _busy_seen(self, payload: bytes) -> None:
        try:
            busy = wire.decode_busy(payload)
        except wire.WireError as exc:
            self.rejected += 1
            log.warning("rejected a BUSY sample (%s)", exc)
            return
        self._busy_seq, self._busy_at = busy.seq, time.monotonic()

    def note_busy_wait(self, seq: int, started: float, extended: bool, answered: bool) -> None:
        """A wait made longer than its bound (the autopilot said it was busy) is counted and said."""
        if extended:
            set_log_vehicle(self.instance)
            self.busy_waits += 1
            log.info("tick %d waited %.2f s for its command, the autopilot saying it was still at work%s", seq,
                     time.monotonic() - started, "" if answered else ", and then no more: not waited for")

    def take_commands(self, newer_than: int | None = None) -> bool:
        """Take every command waiting (no wait); True if one was accepted (and newer than ``newer_than``)."""
        set_log_vehicle(self.instance)
        taken = False
        while (payload := self._try_recv_command()) is not None:
            if self.take_command(payload, newer_than) is not None:
                taken = True
        return taken

    def _try_recv_command(self) -> bytes | None:
        link = self.link
        if link is not None and link.connected:
            try:
                payload = link.try_recv()
                if payload is not None:
                    return payload
            except LinkLostError as exc:
                self._link_lost(exc)
        return self._rotors.try_recv()

    def take_command(self, payload: bytes, newer_than: int | None = None) -> wire.RotorSample | None:
        """Decode a command and hand it to the watchdog; None if rejected or older than ``newer_than``."""
        sample = self._decode_command(payload)
        return self.take_rotor_sample(sample, newer_than) if sample is not None else None

    def take_rotor_sample(self, sample: wire.RotorSample, newer_than: int | None = None) -> wire.RotorSample | None:
        """A decoded command (from :meth:`take_command`, or handed over as an object in one process:
        gcs_tools/bench/same_work.py) to the watchdog; None if older than ``newer_than``."""
        if newer_than is not None and sample.seq < newer_than:
            return None
        self.commanded_seq = max(self.commanded_seq, sample.seq)
        event = self.watchdog.received(sample.rotor_speed_rad_s, self.time_s)
        if event:
            log.info("%s at t = %.3f s", event, self.time_s)
        return sample

    def _decode_command(self, payload: bytes) -> wire.RotorSample | None:
        try:
            return wire.decode_rotors(payload)
        except wire.WireError as exc:
            if wire.is_busy(payload):  # on the local link beside the commands: no command, not malformed
                return None
            self.rejected += 1
            log.warning("rejected a rotor sample (%s); keeping the last good command", exc)
            return None

    def _take_disturbances(self) -> None:
        while (payload := self._disturbances.try_recv()) is not None:
            try:
                d = wire.decode_disturbance(payload)
            except wire.WireError as exc:
                self.rejected += 1
                log.warning("rejected a disturbance sample (%s)", exc)
                continue
            self.model.set_disturbance(Disturbance(d.linear_amplitude_m_s2, d.angular_amplitude_rad_s2,
                                                   d.frequency_rad_s, d.phase_rad))
            log.info("disturbance set at t = %.3f s: %s", self.time_s, d)

    def _take_failures(self) -> None:
        while (payload := self._failure_commands.try_recv()) is not None:
            try:
                f = wire.decode_failure(payload)
            except wire.WireError as exc:
                self.rejected += 1
                log.warning("rejected a failure sample (%s); keeping the motors as they were", exc)
                continue
            self.failures = MotorFailures(f.motor_thrust_factor)
            log.warning("motor thrust factors set at t = %.3f s: %s", self.time_s, f.motor_thrust_factor)

    def before_command(self) -> None:
        """This tick's work that needs no command, once its state is out (:meth:`publish_state`), so that it runs
        while the autopilot decides (the vehicle would only wait then): the rotors' energy of the step that led
        here; on a sensor tick (every ``sensor_period_ticks``) the battery stepped and the sensors read over that
        step and sent (:meth:`_publish_sensors`); the disturbance and motor failure samples waiting taken, for this
        tick's step (the failures at the sensor rate)."""
        before, self._stepped_from = self._stepped_from, None
        every = self.settings.sensor_period_ticks
        if before is not None:
            dt_s = self.settings.rates.attitude_dt_s
            if self.battery is not None:  # the power of every tick, the battery stepped at the sensor rate
                k_m = self.battery.torque_coefficient
                w1, w2, w3, w4 = self.state.rotor_speed_rad_s
                shaft_w = w1 * w1 * abs(w1) + w2 * w2 * abs(w2) + w3 * w3 * abs(w3) + w4 * w4 * abs(w4)
                self._shaft_energy_j += k_m * shaft_w * dt_s
                if self.tick % every == 0:
                    period_s = every * dt_s
                    self.battery_state = self.battery.step_power(self.battery_state, self._shaft_energy_j / period_s,
                                                                 period_s)
                    self._shaft_energy_j = 0.0
            if self._sensor_pub is not None and self.tick % every == 0:
                self._publish_sensors(before, dt_s)
        self._take_disturbances()
        if self.tick % every == 0:  # injected failures at the sensor rate
            self._take_failures()
        self.phases.lap("before_command")

    def _publish_sensors(self, before, dt_s: float) -> None:
        """The sensors read over the step from ``before`` to this tick, sent after this tick's state (on the local
        link the state went on, else on ``quad/<i>/sensors`` if somebody listens there; kept in
        :attr:`sensor_payload` for the node's batch). It reaches the autopilot in front of the next state: the
        autopilot observes it at its first position tick after this state's (fcu/node.py
        ``VehicleAutopilot._take_sensors``), the same on every path."""
        reading = self.sensors.read(before, self.state.vehicle, dt_s)
        b = self.battery_state
        battery = (b.voltage_v, b.current_a, b.consumed_mah, b.soc) if b is not None else None
        payload = wire.encode_sensors(self.tick, self.time_s, battery, reading.specific_force_m_s2,
                                      reading.body_rate_rad_s, reading.baro_altitude_m)
        self.sensor_payload = payload  # for the node's sensor batch (put if an autopilot process of several listens)
        if self._on_link:  # after this tick's state, on the link it went on (as on zenoh: put after it, in order)
            try:
                self.link.send(payload)
            except LinkLostError as exc:
                self._link_lost(exc)
        if not self._on_link and self._sensor_matched.matching:
            self._sensor_pub.put(payload)

    def advance(self) -> None:
        """One tick on its command: the watchdog and the motor failures applied, the physics stepped. What needs
        no command (the battery, the sensors, the samples that change the model) is :meth:`before_command`'s,
        called once the next state is out."""
        set_log_vehicle(self.instance)
        rates = self.settings.rates
        t = self.time_s
        command, event = self.watchdog.output(t)
        if event:
            self.command_losses += 1
            log.warning("%s at t = %.3f s", event, t)
        command = self.failures.apply(command)
        before = self.state.vehicle
        if self.trace_path is not None:
            v = self.state.vehicle
            self._trace.append((t, *v.position_m, *v.velocity_m_s, *v.attitude, *v.body_rate_rad_s, *command))  # TRACE_COLUMNS
        self.phases.lap("node")
        self.state = self.model.advance(self.state, command, t, rates.physics_steps_per_attitude, rates.physics_dt_s)
        self.phases.lap("physics")
        self.tick += 1
        self._stepped_from = before  # its energy, battery and sensors: before_command, once the next state is out
        self.phases.lap("node")

    def stats(self) -> dict:
        out = {"ticks": self.tick, "time_s": self.time_s, "rejected": self.rejected,
               "command_losses": self.command_losses, "local_link_ticks": self.link_ticks,
               "busy_waits": self.busy_waits,
               "states_put": self.states_put}
        if self.link is not None:
            out["local_link_spin"] = self.link.spin_figures()
        return out

    def write_trace(self) -> None:
        path = self.trace_path
        if path is None:
            return
        v = self.state.vehicle
        ticks = FlightTable(np.array(self._trace, dtype=float).reshape(-1, len(TRACE_COLUMNS)), TRACE_COLUMNS)
        final = FlightTable(np.array([[self.time_s, *v.position_m, *v.velocity_m_s, *v.attitude, *v.body_rate_rad_s]]),
                            STATE_COLUMNS)
        np.savez(path, **ticks.npz_arrays("ticks"), **final.npz_arrays("final"))


class FleetRoute:
    """The batched route of a vehicle process (bus/session.py FleetKeys): its state and sensor batches, put while
    an autopilot process of several vehicles listens, and the rotor batches that answer them."""

    def __init__(self, session, keys: FleetKeys) -> None:
        self.keys = keys
        self._states = session.declare_publisher(keys.states, express=True)
        self._states_matched = Matched(self._states)
        self._sensors = session.declare_publisher(keys.sensors)
        self._sensors_matched = Matched(self._sensors)
        self.rotors = Receiver(session, keys.rotors)
        self.sent = 0  # batches put
        self.received = 0  # rotor batches received
        self.rejected = 0  # rotor batches rejected whole

    @property
    def listened_to(self) -> bool:
        return self._states_matched.matching

    def put_states(self, entries: list[tuple[int, bytes]]) -> None:
        self._states.put(wire.encode_batch(wire.Kind.STATE_BATCH, entries))
        self.sent += 1

    def put_sensors(self, entries: list[tuple[int, bytes]]) -> None:
        if self._sensors_matched.matching:
            self._sensors.put(wire.encode_batch(wire.Kind.SENSOR_BATCH, entries))
            self.sent += 1

    def split(self, payload: bytes) -> list[tuple[int, bytes]]:
        """A rotor batch's entries; none if it is rejected whole."""
        self.received += 1
        try:
            return wire.split_batch(wire.Kind.ROTOR_BATCH, payload)
        except wire.WireError as exc:
            self.rejected += 1
            log.warning("rejected a rotor batch (%s); keeping the last good commands", exc)
            return []

    def stats(self) -> dict:
        return {"batches_sent": self.sent, "batches_received": self.received, "batches_rejected": self.rejected}


class VehicleNode(SharesPhases):
    """The process's loop: every vehicle ticked on one clock (real time or lockstep)."""

    def __init__(self, vehicles: list[SimulatedVehicle], settings: VehicleNodeSettings, stop: threading.Event,
                 session=None) -> None:
        if not vehicles:
            raise ValueError("a vehicle process needs at least one vehicle")
        self.vehicles = vehicles
        self._by_instance = {v.instance: v for v in vehicles}
        # The batched route (with a session): keyed by the first instance, which no other vehicle process has.
        self.fleet = FleetRoute(session, FleetKeys(vehicles[0].instance)) if session is not None else None
        self.settings = settings
        self.stop = stop
        self.ready = threading.Event()
        self.scheduler: DeadlineScheduler | None = None
        self.lockstep_started: float | None = None  # monotonic time every autopilot had answered
        self.finished: float | None = None
        self._phases = NO_PHASES

    @property
    def tick(self) -> int:
        return self.vehicles[0].tick

    @property
    def time_s(self) -> float:
        return self.vehicles[0].time_s

    @property
    def rejected(self) -> int:
        return sum(v.rejected for v in self.vehicles) + (self.fleet.rejected if self.fleet is not None else 0)

    # -- the two loops -----------------------------------------------------------------------
    def interrupt(self) -> None:
        """Wake a blocked read at once (on SIGINT/SIGTERM): the loop then sees ``stop`` and ends."""
        for v in self.vehicles:
            v.close()
        if self.fleet is not None:
            self.fleet.rotors.close()

    def run(self) -> None:
        try:
            (self._run_lockstep if self.settings.lockstep else self._run_realtime)()
        finally:
            self.finished = time.monotonic()
            for v in self.vehicles:
                v.close()
                v.write_trace()
            if self.fleet is not None:
                self.fleet.rotors.close()

    def _done(self) -> bool:
        d = self.settings.duration_s
        return self.stop.is_set() or (d is not None and self.time_s >= d - 1e-12)

    def _publish(self, vehicles: list[SimulatedVehicle]) -> None:
        """This tick's states, then what each vehicle does before its command (SimulatedVehicle.before_command:
        its sensors on a sensor tick, each sample after its state; the batched route's sensor batch after the state
        batch), while the autopilots decide."""
        self._publish_states(vehicles)
        self._before_commands(vehicles)

    def _publish_states(self, vehicles: list[SimulatedVehicle]) -> None:
        fleet = self.fleet
        if fleet is not None and fleet.listened_to:
            fleet.put_states([(v.instance, v.publish_state()) for v in vehicles])
            self.phases.lap("put")
        else:
            for v in vehicles:
                v.publish_state()
        if not self.ready.is_set():
            self.ready.set()

    def _before_commands(self, vehicles: list[SimulatedVehicle]) -> None:
        """Each vehicle's work before its command (its sensors on a sensor tick, sent after its state); the sensors
        for an autopilot process of several as one batch."""
        entries = []
        for v in vehicles:
            v.before_command()
            if v.sensor_payload is not None:
                entries.append((v.instance, v.sensor_payload))
                v.sensor_payload = None
        if entries and self.fleet is not None:
            self.fleet.put_sensors(entries)

    def _deliver(self, payload: bytes) -> None:
        """A rotor batch's commands to their vehicles (a vehicle the lockstep does not wait for takes only answers
        to the last two ticks, as from its own key); entries of other processes' vehicles ignored."""
        for instance, command in self.fleet.split(payload):
            v = self._by_instance.get(instance)
            if v is not None:
                v.take_command(command, None if v.present or not self.settings.lockstep else v.tick - 2)

    def _take_batches(self) -> None:
        """Every rotor batch waiting (no wait)."""
        if self.fleet is not None:
            while (payload := self.fleet.rotors.try_recv()) is not None:
                self._deliver(payload)

    def _await_answer(self, v: SimulatedVehicle, seq: int, timeout_s: float) -> bool:
        """Wait for the command answering tick ``seq`` of ``v``: on its own key or, from an autopilot process of
        several, in a rotor batch (which answers the others of the batch too)."""
        if v.single_route or self.fleet is None:
            return v.await_command(seq, timeout_s, self.stop)
        started = time.monotonic()
        deadline, extended = started + timeout_s, False
        while v.commanded_seq < seq and not self.stop.is_set():
            payload = self.fleet.rotors.recv(max(deadline - time.monotonic(), 0.0))
            self.phases.lap("exchange")
            if payload is None:
                busy_until = v.busy_until(seq)  # its autopilot process said it is still at work
                if busy_until is None:
                    v.note_busy_wait(seq, started, extended, answered=False)
                    return False
                deadline, extended = busy_until, True
                continue
            self._deliver(payload)
            self.phases.lap("decode")
        v.note_busy_wait(seq, started, extended, answered=v.commanded_seq >= seq)
        return v.commanded_seq >= seq

    def _run_realtime(self) -> None:
        # The young collections in the loop's slack, as the autopilot's (no other Python thread while it ticks:
        # docs/field-notes.md, "Real-time loops: no other Python thread while the loop ticks (issue 15)").
        YOUNG_COLLECTIONS.by_loop = True
        try:
            with realtime_scheduling():  # SCHED_FIFO where permitted (bus.process)
                self._realtime_loop()
        finally:
            YOUNG_COLLECTIONS.by_loop = False

    def _realtime_loop(self) -> None:
        scheduler = self.scheduler = DeadlineScheduler(self.settings.rates.attitude_dt_s)
        idle_work = [YOUNG_COLLECTIONS.idle]
        while not self._done():
            scheduler.wait()
            self._publish(self.vehicles)  # all first: the autopilots start on them while we step
            self._take_batches()
            for v in self.vehicles:
                v.take_commands()
                v.advance()
            run_idle(idle_work, scheduler.next_deadline - IDLE_MARGIN_S)
        log.info("real-time loop: %s", scheduler.report().line())

    def log_report(self) -> None:
        """The real-time loop's jitter so far, as a log line (from the main thread: bus.process.run_node)."""
        if self.scheduler is not None and not self.settings.lockstep:
            log.info("real-time loop: %s", self.scheduler.report().line())

    def _run_lockstep(self) -> None:
        s = self.settings
        answering = True  # some autopilot answers: paced at speed; none: free-running at max(speed, 1)
        pacer = Pacer(s.speed)
        while not self._done():
            self._phases.start(self.tick)
            if self.lockstep_started is None:  # tick 0: until every autopilot has answered it
                self._await_every_autopilot()
                if self.stop.is_set():
                    return
                self.phases = self._phases.fresh()  # from every autopilot's first answer on, as lockstep_wall_s
                self._phases.start(self.tick)
                pacer.restart(self.time_s)
                for v in self.vehicles:
                    v.advance()
            else:
                self._lockstep_tick()
                now_answering = any(v.present for v in self.vehicles)
                if now_answering != answering:
                    answering = now_answering
                    pacer = Pacer(s.speed if answering else max(s.speed, 1.0))
                    pacer.restart(self.time_s)
                    set_log_vehicle(None)
                    if not answering:
                        log.warning("no autopilot answers: free-running at %gx real time", max(s.speed, 1.0))
            pacer.wait(self.time_s)
            self._phases.lap("pace")

    def _lockstep_tick(self) -> None:
        """Publish this tick's states; wait for the answers of the vehicles whose autopilots answer, take what the
        others' send (an autopilot answering again is waited for from then on). Each vehicle is advanced as soon
        as it has its command: its physics runs while the autopilots still work on the next ones' (the vehicles
        are independent, so the order changes no flight)."""
        s = self.settings
        tick = self.tick
        self._publish(self.vehicles)  # the sensors after the states: read while the autopilots decide
        deadline = time.monotonic() + s.lockstep_wait_s  # one wait per tick, however many are silent
        for v in self.vehicles:
            if v.present:
                if not self._await_answer(v, tick, max(deadline - time.monotonic(), 0.0)):
                    if self.stop.is_set():
                        return  # the vehicles end at this tick, some advanced, some not: a stop is no flight
                    v.present = False
                    log.warning("autopilot did not answer tick %d within %.2f s: not waited for (free-running)",
                                tick, s.lockstep_wait_s)
            else:
                answered = v.commanded_seq
                self._take_batches()
                if v.take_commands(newer_than=tick - 2) or v.commanded_seq > answered:
                    v.present = True
                    log.info("autopilot answering again at t = %.3f s: lockstep resumed", v.time_s)
            v.advance()

    def _await_every_autopilot(self) -> None:
        """At t = 0, until each vehicle's autopilot has answered the first tick (states published again
        every ``lockstep_wait_s`` for an autopilot that starts later)."""
        s = self.settings
        waiting = [v for v in self.vehicles if not v.seen]
        while waiting and not self.stop.is_set():
            self._publish(waiting)  # again only after a whole wait: an answered state is never repeated
            deadline = time.monotonic() + s.lockstep_wait_s
            for v in waiting:
                if self._await_answer(v, v.tick, max(deadline - time.monotonic(), 0.0)):
                    v.seen = v.present = True
                    log.info("autopilot answered at t = %.3f s", v.time_s)
            waiting = [v for v in waiting if not v.seen]
        if not self.stop.is_set():
            self.lockstep_started = time.monotonic()
            set_log_vehicle(None)
            log.info("every autopilot answered: lockstep running (%d vehicle(s))", len(self.vehicles))

    def stats(self) -> dict:
        out = {"ticks": self.tick, "time_s": self.time_s, "rejected": self.rejected,
               "vehicles": {str(v.instance): v.stats() for v in self.vehicles}}
        if self.fleet is not None:
            out["fleet"] = self.fleet.stats()
        if self.lockstep_started is not None and self.finished is not None:
            out["lockstep_wall_s"] = self.finished - self.lockstep_started
            if self._phases is not NO_PHASES:
                out["lockstep_phases"] = self._phases.report()
        if self.scheduler is not None:
            out["realtime"] = dataclasses.asdict(self.scheduler.report())
        return out


def read_trace(path: str | Path) -> tuple[FlightTable, FlightTable]:
    """A trace written by ``--trace``: (every tick, the final state as a table of one row)."""
    return FlightTable.from_npz(path, "ticks"), FlightTable.from_npz(path, "final")
