"""The lockstep tick's order: what the vehicle and the autopilot wait for, and what each does in the other's time.

The pair's tick is the autopilot's chain (its decide) plus the vehicle's (decode, step, encode); only what lies off
those chains runs beside the other side's. These tests hold the order that keeps work off them:

- the vehicle sends a tick's state first, then reads and sends that tick's sensors and takes the samples that change
  its model (sim/node.py ``before_command``), and only then waits for the command (the autopilot decides meanwhile);
- the autopilot's decide does not observe the vehicle nor serve MAVLink input (but in a tick with nothing prepared):
  both run after the command is out (fcu/node.py ``VehicleAutopilot.report``), the observation before the MAVLink
  output (its rotor speeds against the command before this one), the next tick's input after it;
- a position tick observes the newest sensor sample of an earlier vehicle tick than its state's, whatever arrived;
- a request handed to a tick twice (an input served again before that tick) is answered once.
"""

from __future__ import annotations

import threading
from types import SimpleNamespace

from bus import wire
from bus.session import VehicleKeys
from fcu.core.arming_checks import HEALTHY_VEHICLE
from fcu.core.injected_failures import HEALTHY
from fcu.mavlink.edge import GcsInput
from gcs_tools.bench.edge import ScriptedSession
from quadrotor.params import load_vehicle
from quadrotor.rates import LoopRates
from quadrotor.state import at_rest

RATES = LoopRates(physics_hz=1000.0, attitude_hz=500.0, position_hz=100.0)


class RecordingLink:
    """The local link as the vehicle uses it, recording every send and receive in order; each receive answers the
    latest state sent (a hover command)."""

    connected = True

    def __init__(self, calls: list) -> None:
        self.calls = calls
        self._last_state: wire.StateSample | None = None

    def send(self, payload: bytes) -> None:
        kind = payload[2]
        if kind == int(wire.Kind.STATE):
            self._last_state = wire.decode_state(payload)
        self.calls.append(("send", wire.Kind(kind).name, wire.sample_seq(payload)))

    def recv(self, timeout_s: float) -> bytes:
        s = self._last_state
        self.calls.append(("recv", s.seq))
        return wire.encode_rotors(s.seq, s.time_s, (400.0,) * 4, False)

    def try_recv(self) -> None:
        return None

    def close(self) -> None:
        pass

    def spin_figures(self) -> dict:
        return {}


def _vehicle(calls: list):
    import numpy as np

    from sim.battery import BatteryModel, BatteryParams
    from sim.dynamics import QuadrotorModel
    from sim.node import SimulatedVehicle, VehicleNode, VehicleNodeSettings
    from sim.sensors import SensorNoise, Sensors

    params = load_vehicle()
    model = QuadrotorModel(params)
    settings = VehicleNodeSettings(RATES, lockstep=True, local_link=False)
    vehicle = SimulatedVehicle(model, model.initial_state(at_rest((0.0, 0.0, 0.0))), ScriptedSession(),
                               VehicleKeys(0), settings,
                               battery=BatteryModel(BatteryParams(), params.torque_coefficient),
                               sensors=Sensors(SensorNoise(), np.random.default_rng(1), params.gravity_m_s2))
    vehicle.link = RecordingLink(calls)
    vehicle.present = vehicle.seen = True
    node = VehicleNode([vehicle], settings, threading.Event())
    node.lockstep_started = 0.0
    return vehicle, node


def test_the_vehicle_sends_a_ticks_state_then_its_sensors_then_waits_for_the_command() -> None:
    # GIVEN a lockstep vehicle with a battery and sensors (every 5th tick) on a local link that answers each state
    calls: list = []
    vehicle, node = _vehicle(calls)
    # WHEN it ticks past two sensor ticks
    for _ in range(11):
        node._lockstep_tick()
    # THEN on a sensor tick the state goes first, the sensors of that same tick next, then the wait for the command
    at5 = calls.index(("send", "STATE", 5))
    assert calls[at5:at5 + 3] == [("send", "STATE", 5), ("send", "SENSORS", 5), ("recv", 5)]
    at10 = calls.index(("send", "STATE", 10))
    assert calls[at10:at10 + 3] == [("send", "STATE", 10), ("send", "SENSORS", 10), ("recv", 10)]
    # AND on the other ticks nothing but the state and the wait
    assert [c for c in calls if c[0] == "send" and c[1] == "SENSORS"] == [("send", "SENSORS", 5),
                                                                          ("send", "SENSORS", 10)]
    assert calls[:4] == [("send", "STATE", 0), ("recv", 0), ("send", "STATE", 1), ("recv", 1)]


def test_a_step_onto_a_sensor_tick_leaves_its_sensors_and_battery_to_after_the_next_state() -> None:
    # GIVEN a vehicle four ticks in
    calls: list = []
    vehicle, node = _vehicle(calls)
    for _ in range(4):
        node._lockstep_tick()
    battery, energy = vehicle.battery_state, vehicle._shaft_energy_j
    # WHEN it steps onto the sensor tick (its command taken)
    vehicle.take_command(wire.encode_rotors(4, vehicle.time_s, (400.0,) * 4, False))
    vehicle.advance()
    # THEN nothing but the step is done (the step is the vehicle's part of the critical path): no energy summed, no
    # battery stepped, no sensors read or sent
    assert vehicle.tick == 5 and vehicle.sensor_payload is None
    assert vehicle.battery_state is battery and vehicle._shaft_energy_j == energy
    assert ("send", "SENSORS", 5) not in calls
    # AND once the state is out, the energy, the battery and the sensors of that tick follow
    vehicle.publish_state()
    vehicle.before_command()
    assert calls[-2:] == [("send", "STATE", 5), ("send", "SENSORS", 5)]
    assert wire.decode_sensors(vehicle.sensor_payload).seq == 5 and vehicle.battery_state is not battery
    assert vehicle._shaft_energy_j == 0.0  # summed over the period and spent on the battery's step


def test_the_samples_that_change_the_model_are_taken_before_the_command_is_awaited() -> None:
    # GIVEN a lockstep vehicle, and a disturbance sample from its autopilot waiting on its key
    from quadrotor.disturbance import uniform_disturbance

    calls: list = []
    vehicle, node = _vehicle(calls)
    d = uniform_disturbance(0.5, 1.0)
    payload = wire.encode_disturbance(1, 0.0, d.linear_amplitude_m_s2, d.angular_amplitude_rad_s2,
                                      d.frequency_rad_s, d.phase_rad)
    vehicle._disturbances._subscriber.queue.append(payload)
    vehicle.model.set_disturbance = lambda disturbance: calls.append(("disturbance",))
    # WHEN it ticks once
    node._lockstep_tick()
    # THEN the sample was taken after the state went out and before the command was awaited
    assert calls[:3] == [("send", "STATE", 0), ("disturbance",), ("recv", 0)]


class RecordingEdge:
    """What VehicleAutopilot uses of the MAVLink edge, recording the calls in order."""

    def __init__(self, calls: list) -> None:
        self.calls = calls
        self.sensors = None
        self.battery = SimpleNamespace(warning=0)
        self.failures = SimpleNamespace(motor_thrust_factor=HEALTHY)
        self.parameters = SimpleNamespace(forward_disturbance=lambda: None)

    def apply_faults(self, state, now_s, valid):
        self.calls.append(("apply_faults", now_s))
        return state, valid

    def handle_input(self, now_s, wall_s) -> GcsInput:
        self.calls.append(("handle_input", now_s))
        return GcsInput((), False, HEALTHY_VEHICLE)

    def observe_vehicle(self, now_s, state, rotor_speed_rad_s) -> None:
        self.calls.append(("observe_vehicle", now_s))

    def handle_output(self, wall_s, result, loop_load) -> None:
        self.calls.append(("handle_output", result.telemetry.time_s))

    def statustext(self, severity, text) -> None:
        pass


def _autopilot(calls: list):
    from fcu.core.autopilot import Autopilot
    from fcu.core.parameters import ParameterTable
    from fcu.node import AutopilotNodeSettings, VehicleAutopilot

    autopilot = Autopilot(load_vehicle(), ParameterTable.with_gains(None, "hybrid"), RATES)
    served = VehicleAutopilot(autopilot, RecordingEdge(calls), ScriptedSession(), VehicleKeys(0),
                              AutopilotNodeSettings())
    served._put_rotors = lambda payload: calls.append(("put", wire.decode_rotors(payload).time_s))
    return served


def _state(k: int) -> wire.StateSample:
    state = at_rest((0.0, 0.0, 0.0))
    return wire.decode_state(wire.encode_state(k, k * RATES.attitude_dt_s, state, (0.0,) * 4, True, True))


def test_the_autopilot_observes_the_vehicle_and_serves_input_after_its_command_is_out() -> None:
    # GIVEN a vehicle's autopilot in the process
    calls: list = []
    served = _autopilot(calls)
    dt = RATES.attitude_dt_s
    # WHEN it answers its first tick (nothing prepared before it)
    served.answer(served.accept_sample(_state(0)))
    # THEN that tick serves its input itself, before the core; after the command: the observation (a position
    # tick) before the MAVLink output, the next tick's input after it, on this state's time
    assert calls == [("apply_faults", 0.0), ("handle_input", 0.0), ("put", 0.0), ("observe_vehicle", 0.0),
                     ("handle_output", 0.0), ("handle_input", 0.0)]
    # WHEN it answers the next ticks
    for k in range(1, 6):
        calls.clear()
        served.answer(served.accept_sample(_state(k)))
        # THEN the decide before the command is the faults alone: no observation, no MAVLink input
        assert calls[:2] == [("apply_faults", k * dt), ("put", k * dt)]
        observed = [("observe_vehicle", k * dt)] if k % RATES.attitude_ticks_per_position == 0 else []
        assert calls[2:] == [*observed, ("handle_output", k * dt), ("handle_input", k * dt)]


def test_after_ticks_without_a_state_the_next_tick_serves_its_input_afresh() -> None:
    # GIVEN an autopilot that prepared its next tick's input, then went without a vehicle state
    calls: list = []
    served = _autopilot(calls)
    served.answer(served.accept_sample(_state(0)))
    served.edge = None  # what the service without a state does with the edge is not the point here
    served.service_without_state()
    served.edge = RecordingEdge(calls)
    calls.clear()
    # WHEN the state comes back
    served.answer(served.accept_sample(_state(1)))
    # THEN its tick serves the input itself (what was prepared may have been answered without a state)
    assert calls[:3] == [("apply_faults", RATES.attitude_dt_s), ("handle_input", RATES.attitude_dt_s),
                         ("put", RATES.attitude_dt_s)]


def _sensors(k: int) -> bytes:
    return wire.encode_sensors(k, k * RATES.attitude_dt_s, (12.0, 1.0, float(k), 0.9), (0.0, 0.0, 9.8),
                               (0.0, 0.0, 0.0), 0.0)


def test_a_position_tick_observes_the_newest_sensor_sample_of_an_earlier_vehicle_tick() -> None:
    # GIVEN an autopilot whose sensor samples of ticks 0 and 5 arrived, and that of tick 10 too (by chance early)
    calls: list = []
    served = _autopilot(calls)
    for k in (0, 5, 10):
        served.sensors_arrived(_sensors(k))
    # WHEN it observes the vehicle at the position tick of state 10
    served._take_sensors(10)
    # THEN it sees the sample of tick 5 (the previous sensor tick), and keeps that of tick 10 for the next
    assert served.edge.sensors.seq == 5
    served._take_sensors(15)
    assert served.edge.sensors.seq == 10
    # AND a sample of the observed tick alone changes nothing yet
    served.sensors_arrived(_sensors(20))
    served._take_sensors(20)
    assert served.edge.sensors.seq == 10


def test_a_request_handed_to_a_tick_twice_is_answered_once() -> None:
    # GIVEN the MAVLink edge with an arm command from a ground station
    from pymavlink.dialects.v20 import common as mavlink

    from fcu.core.autopilot import Autopilot
    from fcu.core.parameters import ParameterTable
    from fcu.core.tick import TickInput
    from fcu.mavlink.edge import MavlinkEdge
    from gcs_tools.bench.edge import ScriptedLinks
    from quadrotor.geodesy import DEFAULT_ORIGIN, LocalFrame

    sent: list = []
    links = ScriptedLinks(1, 1, lambda message, frame: sent.append(message))
    autopilot = Autopilot(load_vehicle(), ParameterTable.with_gains(None, "hybrid"), RATES)
    edge = MavlinkEdge(links, autopilot, LocalFrame(DEFAULT_ORIGIN))
    links.deliver(mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                                       1, 0, 0, 0, 0, 0, 0))
    # WHEN the input is served twice before the tick (a tick prepared, then served again)
    first = edge.handle_input(0.0, 0.0)
    again = edge.handle_input(0.0, 0.0)
    # THEN the tick is handed the request once, and its reply acknowledges it once
    assert len(first.requests) == 1 and again.requests == first.requests
    result = autopilot.tick(TickInput(at_rest((0.0, 0.0, 0.0)), 0.0, True, True, again.requests,
                                      again.gcs_link_lost, again.health))
    edge.handle_output(0.0, result, 0.0)
    assert [m.command for m in sent if m.get_type() == "COMMAND_ACK"] == [mavlink.MAV_CMD_COMPONENT_ARM_DISARM]
    # AND the next tick is handed nothing more
    assert edge.handle_input(0.002, 0.002).requests == ()
