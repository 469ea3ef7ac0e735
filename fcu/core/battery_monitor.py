"""Battery warning levels and the low-battery failsafe, as PX4's battery library and commander do them.

Pure: :func:`step` takes the previous :class:`BatteryMonitor`, the remaining charge the vehicle
reports, whether the vehicle flies and the thresholds, and returns the next monitor and what to
do. Levels (PX4's ``battery_status.warning``): NONE above BAT_LOW_THR, LOW, CRITICAL below
BAT_CRIT_THR, EMERGENCY below BAT_EMERGEN_THR; as in PX4 a level only rises (a sagging voltage
that recovers under a lighter load does not clear a warning). COM_LOW_BAT_ACT decides the action
when a level is reached in flight: 0 warn only, 2 land at CRITICAL, 3 return at CRITICAL and land
at EMERGENCY. Each new level is announced once.
"""

from __future__ import annotations

import enum
from typing import NamedTuple


class BatteryWarning(enum.IntEnum):
    NONE = 0
    LOW = 1
    CRITICAL = 2
    EMERGENCY = 3


class LowBatteryAction(enum.IntEnum):
    """COM_LOW_BAT_ACT, PX4's values."""

    WARNING = 0
    LAND = 2
    RETURN_THEN_LAND = 3


class FailsafeAction(enum.Enum):
    NONE = "none"
    RETURN = "return"
    LAND = "land"


class BatteryThresholds(NamedTuple):
    low: float = 0.15  # BAT_LOW_THR
    critical: float = 0.07  # BAT_CRIT_THR
    emergency: float = 0.05  # BAT_EMERGEN_THR
    action: LowBatteryAction = LowBatteryAction.WARNING  # COM_LOW_BAT_ACT

    @classmethod
    def from_parameters(cls, params) -> BatteryThresholds:
        return cls(params.get("BAT_LOW_THR"), params.get("BAT_CRIT_THR"), params.get("BAT_EMERGEN_THR"),
                   LowBatteryAction(int(params.get("COM_LOW_BAT_ACT"))))


class BatteryMonitor(NamedTuple):
    warning: BatteryWarning = BatteryWarning.NONE
    remaining: float | None = None  # the latest reported state of charge [0, 1]; None: no battery heard


class BatteryDecision(NamedTuple):
    monitor: BatteryMonitor
    announce: str | None  # a new level reached: what to tell the ground station
    action: FailsafeAction


def warning_level(remaining: float, t: BatteryThresholds) -> BatteryWarning:
    if remaining < t.emergency:
        return BatteryWarning.EMERGENCY
    if remaining < t.critical:
        return BatteryWarning.CRITICAL
    if remaining < t.low:
        return BatteryWarning.LOW
    return BatteryWarning.NONE


def failsafe_action(level: BatteryWarning, action: LowBatteryAction) -> FailsafeAction:
    """What COM_LOW_BAT_ACT does on reaching ``level`` in flight."""
    if action is LowBatteryAction.LAND and level >= BatteryWarning.CRITICAL:
        return FailsafeAction.LAND
    if action is LowBatteryAction.RETURN_THEN_LAND:
        if level is BatteryWarning.EMERGENCY:
            return FailsafeAction.LAND
        if level is BatteryWarning.CRITICAL:
            return FailsafeAction.RETURN
    return FailsafeAction.NONE


_TEXTS = {
    BatteryWarning.LOW: "Low battery level: {pct:.0f} % remaining",
    BatteryWarning.CRITICAL: "Critical battery level: {pct:.0f} % remaining",
    BatteryWarning.EMERGENCY: "Emergency battery level: {pct:.0f} % remaining",
}
_ACTION_TEXTS = {FailsafeAction.RETURN: ", returning", FailsafeAction.LAND: ", landing", FailsafeAction.NONE: ""}


def step(monitor: BatteryMonitor, remaining: float, flying: bool, thresholds: BatteryThresholds) -> BatteryDecision:
    """A new remaining charge [0, 1] (a non-finite value is ignored: the last good one is kept)."""
    if not 0.0 <= remaining <= 1.0:  # NaN fails this too
        return BatteryDecision(monitor, None, FailsafeAction.NONE)
    level = max(monitor.warning, warning_level(remaining, thresholds))
    new = BatteryMonitor(level, remaining)
    if level == monitor.warning:
        return BatteryDecision(new, None, FailsafeAction.NONE)
    action = failsafe_action(level, thresholds.action) if flying else FailsafeAction.NONE
    text = _TEXTS[level].format(pct=100.0 * remaining) + _ACTION_TEXTS[action]
    return BatteryDecision(new, text, action)
