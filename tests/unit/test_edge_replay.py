"""The autopilot's MAVLink edge and core replayed: the same frames and rotor commands as main's code produced.

GIVEN the scripted flight of gcs_tools/bench/edge.py (a ground station uploads a mission, arms, starts it,
asks for a message interval, a message, a speed change and a refused arm; the autopilot flies the mission and
returns to launch, 30 s of vehicle time at 500 Hz against the vehicle model, the node's wall clock on vehicle
time) WHEN it is flown THEN every MAVLink frame the edge sends (its bytes: type, every field, the sequence
number, in the tick it went out in) and every rotor command are those recorded in
``edge_replay_reference.json`` from the code before the edge's per-tick work was cut (commit 1434397 of main),
regenerated once since, when the node moved the vehicle's health and the MAVLink input after the tick's command
(docs/field-notes.md, "Off the lockstep tick's critical path (issue 15, session 8)"): a supervisor request (arm,
mission start) reaches the core a tick later, a stream asked for starts a tick later, the sensors observed are
those of the previous sensor tick (none at tick 0).

The reference holds one CRC-32 per frame (of the tick and the frame's bytes), the counts per message type
and a SHA-256 of the rotor commands; regenerate it only for a change meant to change what goes out:
``PYTHONPATH=. python tests/unit/test_edge_replay.py``. The vehicle model is the Python reference
(sim.dynamics.QuadrotorModel, the scalar backend): a change of its results changes the flight.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

from gcs_tools.bench.edge import frame_digest, rotors_digest, scripted_flight

REFERENCE = Path(__file__).with_name("edge_replay_reference.json")
SECONDS = 30.0


def _fly() -> dict:
    frames: list[tuple[int, str, int]] = []
    shown: list[tuple[int, dict]] = []
    rotors: list[tuple] = []

    def on_frame(tick, message, data) -> None:
        frames.append((tick, message.get_type(), frame_digest(tick, data)))
        shown.append((tick, message.to_dict()))

    run = scripted_flight(SECONDS, on_frame=on_frame, on_rotors=lambda tick, speeds: rotors.append(speeds))
    return {"seconds": SECONDS, "ticks": run.ticks, "counts": dict(sorted(Counter(t for _, t, _ in frames).items())),
            "frame_crc32": "".join(f"{crc:08x}" for _, _, crc in frames), "rotors_sha256": rotors_digest(rotors),
            "_frames": frames, "_shown": shown}


def test_the_edge_sends_the_same_frames_and_the_core_the_same_rotor_commands_as_before():
    reference = json.loads(REFERENCE.read_text())
    flown = _fly()
    assert flown["ticks"] == reference["ticks"]
    assert flown["counts"] == reference["counts"]
    expected = [reference["frame_crc32"][i:i + 8] for i in range(0, len(reference["frame_crc32"]), 8)]
    got = [f"{crc:08x}" for _, _, crc in flown["_frames"]]
    first = next((i for i, (a, b) in enumerate(zip(got, expected, strict=True)) if a != b), None)
    if first is not None:
        tick, fields = flown["_shown"][first]
        raise AssertionError(f"frame {first} (tick {tick}, {fields['mavpackettype']}) differs from the reference; "
                             f"now: {fields}")
    assert flown["rotors_sha256"] == reference["rotors_sha256"]


def test_the_replay_covers_the_mission_and_the_streams():
    # the reference is worth comparing against: the flight is not a vehicle idling on the ground
    counts = json.loads(REFERENCE.read_text())["counts"]
    assert counts["MISSION_ITEM_REACHED"] == 5 and counts["COMMAND_ACK"] == 6 and counts["STATUSTEXT"] >= 8
    for streamed in ("ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "GPS_RAW_INT", "HOME_POSITION",
                     "POSITION_TARGET_GLOBAL_INT", "ATTITUDE_TARGET", "HIGHRES_IMU", "BATTERY_STATUS", "SYS_STATUS",
                     "SCALED_PRESSURE", "SERVO_OUTPUT_RAW", "ACTUATOR_OUTPUT_STATUS", "MISSION_CURRENT"):
        assert counts[streamed] > 0, streamed


if __name__ == "__main__":
    flown = _fly()
    REFERENCE.write_text(json.dumps({k: v for k, v in flown.items() if not k.startswith("_")}, indent=1) + "\n")
    print(f"wrote {REFERENCE}: {len(flown['_frames'])} frames over {flown['ticks']} ticks")
