"""The link between the vehicle process (sim) and the autopilot process (fcu) over Eclipse Zenoh.

- :mod:`bus.wire`: the binary encoding of every sample, versioned, documented in one place.
- :mod:`bus.session`: key expressions per vehicle and the zenoh configuration (loopback only,
  multicast scouting off, explicit endpoints, fast connect retry; or a user's json5 file).
- :mod:`bus.timing`: the deadline scheduler of the real-time loops, with overrun and jitter stats.
"""
