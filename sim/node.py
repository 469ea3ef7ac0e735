"""The vehicle process: owns the model and the clock of the physics, talks to the autopilot over zenoh.

Each tick (one autopilot period) it publishes the state, takes the rotor command, and advances
the physics by ``physics_steps_per_attitude`` steps:

- real time: ticks on a deadline scheduler; the latest command received is applied.
- lockstep: the vehicle waits for the command that answers this tick's state, then advances;
  unpaced, or paced at ``speed`` times real time. Before the autopilot first answers it waits
  (at t = 0); if the autopilot stops answering it free-runs at ``max(speed, 1)`` times real
  time, and the rotor watchdog stops the rotors after ``command_timeout_s`` of vehicle time.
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
from bus.timing import DeadlineScheduler, Pacer
from quadrotor.disturbance import Disturbance
from quadrotor.flight_sample import STATE_COLUMNS, VECTORS, FlightTable
from quadrotor.rates import LoopRates
from sim.dynamics import QuadrotorModel, SimState
from sim.failsafe import RotorWatchdog

log = logging.getLogger("sim")

# The trace (--trace FILE.npz): per tick, before the step, the state and the rotor speeds applied; named
# columns of the flight sample schema (read it with read_trace). "final" is the state after the last step.
TRACE_COLUMNS = (*STATE_COLUMNS, *VECTORS["rotor_speed_rad_s"])


@dataclass(frozen=True)
class VehicleNodeSettings:
    rates: LoopRates = LoopRates()
    lockstep: bool = False
    speed: float = 0.0  # lockstep pace, times real time; 0 = as fast as possible
    command_timeout_s: float = 0.05  # vehicle time without a rotor command before the rotors stop
    lockstep_wait_s: float = 0.5  # wall time a lockstep tick waits for its command before free-running
    duration_s: float | None = None  # stop at this vehicle time
    trace_path: Path | None = None  # write the state at every tick here (npz, TRACE_COLUMNS) on exit


class VehicleNode:
    def __init__(self, model: QuadrotorModel, start: SimState, session, keys: VehicleKeys,
                 settings: VehicleNodeSettings, stop: threading.Event) -> None:
        self.model = model
        self.state = start
        self.settings = settings
        self.stop = stop
        self.keys = keys
        self._state_pub = session.declare_publisher(keys.state, express=True)
        self._rotors = Receiver(session, keys.rotors)
        self._disturbances = Receiver(session, keys.disturbance)
        self.watchdog = RotorWatchdog(settings.command_timeout_s)
        self.tick = 0
        self.rejected = 0
        self.ready = threading.Event()
        self._trace: list[tuple] = []
        self.scheduler: DeadlineScheduler | None = None
        self.lockstep_started: float | None = None  # monotonic time of the autopilot's first answer
        self.finished: float | None = None

    @property
    def time_s(self) -> float:
        return self.tick * self.settings.rates.attitude_dt_s

    # -- the two loops -----------------------------------------------------------------------
    def interrupt(self) -> None:
        """Wake a blocked read at once (on SIGINT/SIGTERM): the loop then sees ``stop`` and ends."""
        self._rotors.close()
        self._disturbances.close()

    def run(self) -> None:
        try:
            (self._run_lockstep if self.settings.lockstep else self._run_realtime)()
        finally:
            self.finished = time.monotonic()
            self._rotors.close()
            self._disturbances.close()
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

    # -- pieces ------------------------------------------------------------------------------
    def _publish_state(self) -> None:
        st = self.state
        self._state_pub.put(wire.encode_state(self.tick, self.time_s, st.vehicle, st.rotor_speed_rad_s,
                                              bool(st.on_ground), self.settings.lockstep))
        if not self.ready.is_set():
            self.ready.set()

    def _await_command(self, seq: int, timeout_s: float) -> bool:
        """Wait for the command answering tick ``seq`` (older answers are taken and superseded)."""
        while not self.stop.is_set():
            payload = self._rotors.recv(timeout_s)
            if payload is None:
                return False
            sample = self._take_command(payload)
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

    def _advance(self) -> None:
        self._take_disturbances()
        rates = self.settings.rates
        t = self.time_s
        command, event = self.watchdog.output(t)
        if event:
            log.warning("%s at t = %.3f s", event, t)
        if self.settings.trace_path is not None:
            v = self.state.vehicle
            self._trace.append((t, *v.position_m, *v.velocity_m_s, *v.attitude, *v.body_rate_rad_s, *command))  # TRACE_COLUMNS
        self.state = self.model.advance(self.state, command, t, rates.physics_steps_per_attitude, rates.physics_dt_s)
        self.tick += 1

    def stats(self) -> dict:
        out = {"ticks": self.tick, "time_s": self.time_s, "rejected": self.rejected}
        if self.lockstep_started is not None and self.finished is not None:
            out["lockstep_wall_s"] = self.finished - self.lockstep_started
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
