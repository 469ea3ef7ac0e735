"""The autopilot's MAVLink edge: the only place where MAVLink messages, frames, degrees and NED meet the typed core."""
