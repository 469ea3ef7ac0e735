"""The ground station: a MAVLink client library for scripts, mission files, and the vehicle commands (upload, fly, param, ...)."""
