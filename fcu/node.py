"""The autopilot process: the control loop against the vehicle's state over zenoh.

It follows the vehicle's clock mode, which every state sample carries:

- lockstep: each state sample is answered at once with the rotor command for that tick (the
  vehicle waits for it); no sample for ``lockstep_silence_s`` of wall time is reported.
- real time: its own deadline scheduler at the attitude rate runs the loop on the latest state;
  a state older than ``state_timeout_s`` stops the commands (reported) until fresh state returns.

Vehicle time going backwards means the vehicle restarted: the loop is reset and the mission
starts again from its beginning.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from dataclasses import dataclass

from bus import wire
from bus.session import Receiver, VehicleKeys
from bus.timing import DeadlineScheduler
from fcu.core.loop import ControlLoop, Reference

log = logging.getLogger("fcu")


@dataclass(frozen=True)
class AutopilotNodeSettings:
    state_timeout_s: float = 0.05  # real time: wall age of the latest state before commands stop
    lockstep_silence_s: float = 1.0  # lockstep: wall time without a tick before it is reported


class AutopilotNode:
    def __init__(self, loop: ControlLoop, reference: Reference, session, keys: VehicleKeys,
                 settings: AutopilotNodeSettings, stop: threading.Event) -> None:
        self.loop = loop
        self.reference = reference
        self.settings = settings
        self.stop = stop
        self._states = Receiver(session, keys.state)
        self._rotors_pub = session.declare_publisher(keys.rotors, express=True)
        self.ready = threading.Event()
        self.ticks = 0
        self.rejected = 0
        self.last: wire.StateSample | None = None
        self.last_received = 0.0  # monotonic time of the latest state
        self.state_lost = False
        self.safe_output = False
        self.scheduler: DeadlineScheduler | None = None

    def interrupt(self) -> None:
        """Wake a blocked read at once (on SIGINT/SIGTERM): the loop then sees ``stop`` and ends."""
        self._states.close()

    def run(self) -> None:
        try:
            while not self.stop.is_set():
                sample = self._next_state(self.settings.lockstep_silence_s)
                if sample is None:
                    continue
                if sample.lockstep:
                    self._answer(sample)
                else:
                    self._run_realtime()
        finally:
            self._states.close()

    def _next_state(self, timeout_s: float) -> wire.StateSample | None:
        payload = self._states.recv(timeout_s)
        if payload is None:
            if not self.state_lost and self.last is not None:
                self.state_lost = True
                log.warning("no vehicle state for %.2f s: not commanding", timeout_s)
            return None
        return self._accept(payload)

    def _accept(self, payload: bytes) -> wire.StateSample | None:
        try:
            sample = wire.decode_state(payload)
        except wire.WireError as exc:
            self.rejected += 1
            log.warning("rejected a state sample (%s); keeping the last good state", exc)
            return None
        previous = self.last
        if previous is not None and sample.time_s < previous.time_s:
            log.warning("vehicle time went back from %.3f s to %.3f s: vehicle restarted, loop reset",
                        previous.time_s, sample.time_s)
            self.loop.reset()
        elif previous is not None and sample.time_s - previous.time_s > self.settings.state_timeout_s:
            log.warning("vehicle state resumed after a gap of %.3f s of vehicle time", sample.time_s - previous.time_s)
        if self.state_lost:
            self.state_lost = False
            log.info("vehicle state back at t = %.3f s: commanding", sample.time_s)
        self.last = sample
        self.last_received = time.monotonic()
        return sample

    def _answer(self, sample: wire.StateSample) -> None:
        command = self.loop.tick(sample.vehicle, self.reference, sample.time_s)
        safe = not bool(self.loop.wrench.valid)
        if safe != self.safe_output:  # say it once when it starts and once when it ends
            self.safe_output = safe
            if safe:
                log.warning("non-finite value in the control loop at t = %.3f s: flying the safe output", sample.time_s)
            else:
                log.info("control loop finite again at t = %.3f s", sample.time_s)
        self._rotors_pub.put(wire.encode_rotors(sample.seq, sample.time_s, command.speed_rad_s, safe))
        self.ticks += 1
        if not self.ready.is_set():
            self.ready.set()

    def _run_realtime(self) -> None:
        """Own deadline scheduler; back to the event loop if the vehicle switches to lockstep."""
        period = self.loop.rates.attitude_dt_s
        scheduler = self.scheduler = DeadlineScheduler(period)
        report_every = round(10 * self.loop.rates.attitude_hz)
        while not self.stop.is_set():
            scheduler.wait()
            while (payload := self._states.try_recv()) is not None:
                self._accept(payload)
            sample = self.last
            if sample is None:
                continue
            if sample.lockstep:
                return
            age = time.monotonic() - self.last_received
            if age > self.settings.state_timeout_s:
                if not self.state_lost:
                    self.state_lost = True
                    log.warning("vehicle state %.0f ms old: not commanding", 1000 * age)
                continue
            self._answer(sample)
            if scheduler.ticks % report_every == 0:
                log.info("real-time loop: %s", scheduler.report().line())

    def stats(self) -> dict:
        """Figures for a benchmark or a status report."""
        out = {"ticks": self.ticks, "rejected": self.rejected}
        if self.scheduler is not None:
            out["realtime"] = dataclasses.asdict(self.scheduler.report())
        return out
