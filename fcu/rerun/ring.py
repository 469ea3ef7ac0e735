"""The sample ring between the control loop and the recorder's flusher thread."""

from __future__ import annotations

import threading
from collections.abc import Sequence

import numpy as np


class SampleRing:
    """A preallocated ring of rows: ``push`` never blocks for long nor grows; when full it overwrites the
    oldest row and counts it in ``dropped``. ``take`` hands the rows since the last take, in order."""

    def __init__(self, capacity: int, width: int) -> None:
        self._rows = np.full((capacity, width), np.nan)
        self._capacity = capacity
        self._written = 0  # rows pushed, ever
        self._taken = 0  # rows taken or dropped, ever
        self.dropped = 0
        self.last_time_s = 0.0  # the first column of the latest row
        self._lock = threading.Lock()

    def push(self, row: Sequence[float]) -> None:
        with self._lock:
            self._rows[self._written % self._capacity] = row
            self.last_time_s = row[0]
            self._written += 1
            if self._written - self._taken > self._capacity:
                self._taken += 1
                self.dropped += 1

    def take(self) -> np.ndarray:
        with self._lock:
            start, stop = self._taken, self._written
            self._taken = stop
            idx = np.arange(start, stop) % self._capacity
            return self._rows[idx]  # fancy indexing copies
