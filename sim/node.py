"""The vehicle process: owns the model and the clock of the physics, talks to the autopilot over zenoh.

Each tick (one autopilot period) it publishes the state, takes the rotor command, and advances
the physics by ``physics_steps_per_attitude`` steps:

- real time: ticks on a deadline scheduler; the latest command received is applied.
- lockstep: the vehicle waits for the command that answers this tick's state, then advances;
  unpaced, or paced at ``speed`` times real time. Before the autopilot first answers it waits
  (at t = 0); if the autopilot stops answering it free-runs at ``max(speed, 1)`` times real
  time, and the rotor watchdog stops the rotors after ``command_timeout_s`` of vehicle time.

Besides the state it publishes, every ``sensor_period_ticks``, the battery (sim/battery.py,
drained by the actual rotor speeds) and the sensors (sim/sensors.py: specific force, gyroscope,
barometer with seeded noise), and it applies the motor failures the autopilot injects
(sim/failures.py). None of these feeds back into the dynamics but the motor failures.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bus import wire
from bus.session import Receiver, VehicleKeys
from bus.tick_phases import NO_PHASES
from bus.timing import DeadlineScheduler, Pacer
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
# the autopilot's whole tick and the transport both ways inside it.
LOCKSTEP_PHASES = ("encode", "put", "exchange", "decode", "physics", "node", "pace")


@dataclass(frozen=True)
class VehicleNodeSettings:
    rates: LoopRates = LoopRates()
    lockstep: bool = False
    speed: float = 0.0  # lockstep pace, times real time; 0 = as fast as possible
    command_timeout_s: float = 0.05  # vehicle time without a rotor command before the rotors stop
    lockstep_wait_s: float = 0.5  # wall time a lockstep tick waits for its command before free-running
    duration_s: float | None = None  # stop at this vehicle time
    trace_path: Path | None = None  # write the state at every tick here (npz, TRACE_COLUMNS) on exit
    sensor_period_ticks: int = 5  # battery and sensors published every this many ticks (100 Hz at 500 Hz)


class VehicleNode:
    def __init__(self, model: QuadrotorModel, start: SimState, session, keys: VehicleKeys,
                 settings: VehicleNodeSettings, stop: threading.Event, *, battery: BatteryModel | None = None,
                 sensors: Sensors | None = None) -> None:
        self.model = model
        self.battery = battery
        self.battery_state = battery.initial_state() if battery is not None else None
        self.sensors = sensors
        self.failures = MotorFailures()
        self._shaft_energy_j = 0.0  # rotor shaft energy since the battery's last step
        self.state = start
        self.settings = settings
        self.stop = stop
        self.keys = keys
        self._state_pub = session.declare_publisher(keys.state, express=True)
        self._rotors = Receiver(session, keys.rotors)
        self._disturbances = Receiver(session, keys.disturbance)
        self._failure_commands = Receiver(session, keys.failure)
        self._sensor_pub = session.declare_publisher(keys.sensors) if sensors is not None else None
        self.watchdog = RotorWatchdog(settings.command_timeout_s)
        self.tick = 0
        self.rejected = 0
        self.ready = threading.Event()
        self._trace: list[tuple] = []
        self.scheduler: DeadlineScheduler | None = None
        self.lockstep_started: float | None = None  # monotonic time of the autopilot's first answer
        self.finished: float | None = None
        self.phases = NO_PHASES  # or a bus.tick_phases.TickPhases(LOCKSTEP_PHASES) (--stats)

    @property
    def time_s(self) -> float:
        return self.tick * self.settings.rates.attitude_dt_s

    # -- the two loops -----------------------------------------------------------------------
    def interrupt(self) -> None:
        """Wake a blocked read at once (on SIGINT/SIGTERM): the loop then sees ``stop`` and ends."""
        self._rotors.close()
        self._disturbances.close()
        self._failure_commands.close()

    def run(self) -> None:
        try:
            (self._run_lockstep if self.settings.lockstep else self._run_realtime)()
        finally:
            self.finished = time.monotonic()
            self._rotors.close()
            self._disturbances.close()
            self._failure_commands.close()
            self._write_trace()

    def _done(self) -> bool:
        d = self.settings.duration_s
        return self.stop.is_set() or (d is not None and self.time_s >= d - 1e-12)

    def _run_realtime(self) -> None:
        scheduler = self.scheduler = DeadlineScheduler(self.settings.rates.attitude_dt_s)
        while not self._done():
            scheduler.wait()
            self._publish_state()
            while (payload := self._rotors.try_recv()) is not None:
                self._take_command(payload)
            self._advance()
            if scheduler.ticks % round(10 * self.settings.rates.attitude_hz) == 0:
                log.info("real-time loop: %s", scheduler.report().line())
        log.info("real-time loop: %s", scheduler.report().line())

    def _run_lockstep(self) -> None:
        s = self.settings
        pacer = Pacer(s.speed)
        seen = present = False
        while not self._done():
            t = self.time_s
            self.phases.start()
            self._publish_state()
            if present or not seen:
                answered = self._await_command(self.tick, s.lockstep_wait_s)
                while not answered and not seen and not self.stop.is_set():
                    self._publish_state()  # nobody there yet: wait at this tick
                    answered = self._await_command(self.tick, s.lockstep_wait_s)
                if self.stop.is_set():
                    break
                if answered and not seen:
                    seen = present = True
                    self.lockstep_started = time.monotonic()
                    self.phases = self.phases.fresh()  # from the first answer on, as lockstep_wall_s
                    self.phases.start()
                    log.info("autopilot answered at t = %.3f s: lockstep running", t)
                    pacer.restart(t)
                elif not answered and present:
                    present = False
                    pacer = Pacer(max(s.speed, 1.0))
                    pacer.restart(t)
                    log.warning("autopilot did not answer tick %d within %.2f s: free-running", self.tick, s.lockstep_wait_s)
            else:
                while (payload := self._rotors.try_recv()) is not None:
                    if self._take_command(payload, newer_than=self.tick - 2) is not None:
                        present = True
                if present:
                    log.info("autopilot answering again at t = %.3f s: lockstep resumed", t)
                    pacer = Pacer(s.speed)
                    pacer.restart(t)
            self._advance()
            pacer.wait(self.time_s)
            self.phases.lap("pace")

    # -- pieces ------------------------------------------------------------------------------
    def _publish_state(self) -> None:
        st = self.state
        payload = wire.encode_state(self.tick, self.time_s, st.vehicle, st.rotor_speed_rad_s, bool(st.on_ground),
                                    self.settings.lockstep)
        self.phases.lap("encode")
        self._state_pub.put(payload)
        self.phases.lap("put")
        if not self.ready.is_set():
            self.ready.set()

    def _await_command(self, seq: int, timeout_s: float) -> bool:
        """Wait for the command answering tick ``seq`` (older answers are taken and superseded)."""
        while not self.stop.is_set():
            payload = self._rotors.recv(timeout_s)
            self.phases.lap("exchange")
            if payload is None:
                return False
            sample = self._take_command(payload)
            self.phases.lap("decode")
            if sample is not None and sample.seq == seq:
                return True
        return False

    def _take_command(self, payload: bytes, newer_than: int | None = None) -> wire.RotorSample | None:
        """Decode a command and hand it to the watchdog; None if rejected or older than ``newer_than``."""
        sample = self._decode_command(payload)
        if sample is None or (newer_than is not None and sample.seq < newer_than):
            return None
        event = self.watchdog.received(sample.rotor_speed_rad_s, self.time_s)
        if event:
            log.info("%s at t = %.3f s", event, self.time_s)
        return sample

    def _decode_command(self, payload: bytes) -> wire.RotorSample | None:
        try:
            return wire.decode_rotors(payload)
        except wire.WireError as exc:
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

    def _publish_sensors(self, before, dt_s: float) -> None:
        reading = self.sensors.read(before, self.state.vehicle, dt_s)
        b = self.battery_state
        battery = (b.voltage_v, b.current_a, b.consumed_mah, b.soc) if b is not None else None
        self._sensor_pub.put(wire.encode_sensors(self.tick, self.time_s, battery, reading.specific_force_m_s2,
                                                 reading.body_rate_rad_s, reading.baro_altitude_m))

    def _advance(self) -> None:
        self._take_disturbances()
        if self.tick % self.settings.sensor_period_ticks == 0:  # injected failures at the sensor rate
            self._take_failures()
        rates = self.settings.rates
        t = self.time_s
        command, event = self.watchdog.output(t)
        if event:
            log.warning("%s at t = %.3f s", event, t)
        command = self.failures.apply(command)
        before = self.state.vehicle
        if self.settings.trace_path is not None:
            v = self.state.vehicle
            self._trace.append((t, *v.position_m, *v.velocity_m_s, *v.attitude, *v.body_rate_rad_s, *command))  # TRACE_COLUMNS
        self.phases.lap("node")
        self.state = self.model.advance(self.state, command, t, rates.physics_steps_per_attitude, rates.physics_dt_s)
        self.phases.lap("physics")
        self.tick += 1
        every = self.settings.sensor_period_ticks
        if self.battery is not None:  # the power of every tick, the battery stepped at the sensor rate
            k_m = self.battery.torque_coefficient
            w1, w2, w3, w4 = self.state.rotor_speed_rad_s
            shaft_w = w1 * w1 * abs(w1) + w2 * w2 * abs(w2) + w3 * w3 * abs(w3) + w4 * w4 * abs(w4)
            self._shaft_energy_j += k_m * shaft_w * rates.attitude_dt_s
            if self.tick % every == 0:
                dt = every * rates.attitude_dt_s
                self.battery_state = self.battery.step_power(self.battery_state, self._shaft_energy_j / dt, dt)
                self._shaft_energy_j = 0.0
        if self._sensor_pub is not None and self.tick % every == 0:
            self._publish_sensors(before, rates.attitude_dt_s)
        self.phases.lap("node")

    def stats(self) -> dict:
        out = {"ticks": self.tick, "time_s": self.time_s, "rejected": self.rejected}
        if self.lockstep_started is not None and self.finished is not None:
            out["lockstep_wall_s"] = self.finished - self.lockstep_started
            if self.phases is not NO_PHASES:
                out["lockstep_phases"] = self.phases.report()
        if self.scheduler is not None:
            out["realtime"] = dataclasses.asdict(self.scheduler.report())
        return out

    def _write_trace(self) -> None:
        path = self.settings.trace_path
        if path is None:
            return
        v = self.state.vehicle
        ticks = FlightTable(np.array(self._trace, dtype=float).reshape(-1, len(TRACE_COLUMNS)), TRACE_COLUMNS)
        final = FlightTable(np.array([[self.time_s, *v.position_m, *v.velocity_m_s, *v.attitude, *v.body_rate_rad_s]]),
                            STATE_COLUMNS)
        np.savez(path, **ticks.npz_arrays("ticks"), **final.npz_arrays("final"))


def read_trace(path: str | Path) -> tuple[FlightTable, FlightTable]:
    """A trace written by ``--trace``: (every tick, the final state as a table of one row)."""
    return FlightTable.from_npz(path, "ticks"), FlightTable.from_npz(path, "final")
