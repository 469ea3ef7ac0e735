"""The vehicle's own failsafe: no rotor command for a while spins the rotors down. Pure; time is vehicle time."""

from __future__ import annotations

from dataclasses import dataclass

STOPPED = (0.0, 0.0, 0.0, 0.0)


@dataclass
class RotorWatchdog:
    """Holds the last command; after ``timeout_s`` of vehicle time without one, commands zero
    (a real ESC stops without its signal: the vehicle falls, or stays landed)."""

    timeout_s: float = 0.05
    command: tuple = STOPPED
    last_command_s: float | None = None
    lost: bool = False

    def received(self, command: tuple, t_s: float) -> str | None:
        """A command arrived at vehicle time ``t_s``; returns an event to report, if any."""
        self.command = command
        self.last_command_s = t_s
        if self.lost:
            self.lost = False
            return "rotor commands resumed"
        return None

    def output(self, t_s: float) -> tuple[tuple, str | None]:
        """The rotor command to apply at ``t_s``, and an event to report, if any."""
        if self.last_command_s is None:
            return STOPPED, None  # never commanded: the rotors have not started
        if t_s - self.last_command_s > self.timeout_s:
            if not self.lost:
                self.lost = True
                return STOPPED, (f"no rotor command for {1000 * (t_s - self.last_command_s):.0f} ms of vehicle time: "
                                 "rotors stopped")
            return STOPPED, None
        return self.command, None
