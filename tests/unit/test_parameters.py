"""The parameter table (fcu.core.parameters) and its file (fcu.storage)."""

from __future__ import annotations

import dataclasses
import json
import math
import random
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fcu import storage
from fcu.core.controllers.gains import GAIN_TYPES, load_gains
from fcu.core.parameters import (
    CONTROLLERS,
    MAX_NAME_LENGTH,
    ParameterTable,
    ParamSpec,
    ParamType,
    to_float32,
)

REPO = Path(__file__).resolve().parents[2]

EXPECTED_NAMES = (
    "FCU_CONTROLLER",
    "PID_KP_XY", "PID_KD_XY", "PID_KI_XY", "PID_KP_Z", "PID_KD_Z", "PID_KI_Z",
    "PID_KP_ATT", "PID_KD_ATT", "PID_KP_YAW", "PID_KD_YAW", "PID_I_LIM", "PID_TILT_MAX",
    "GTC_K_POS", "GTC_K_VEL", "GTC_K_ROT", "GTC_K_ANGVEL",
    "SMC_C_POS", "SMC_K_POS", "SMC_ETA_POS", "SMC_F_POS", "SMC_C_ATT", "SMC_K_ATT", "SMC_ETA_ATT", "SMC_F_ATT",
    "HYB_C_POS", "HYB_K_POS", "HYB_ETA_POS", "HYB_F_POS", "HYB_C_ATT", "HYB_K_ATT", "HYB_ETA_ATT", "HYB_F_ATT",
    "MIS_TAKEOFF_ALT", "MPC_XY_CRUISE", "MIS_DURATION", "NAV_ACC_RAD",
    "COM_DL_LOSS_T", "NAV_DLL_ACT", "COM_DISARM_LAND", "SIM_DIST_AMP", "SIM_DIST_FREQ",
    # offboard and manual control (appended: the indices above stay as they were)
    "MPC_XY_VEL_MAX", "MPC_Z_VEL_MAX_UP", "MPC_Z_VEL_MAX_DN", "MPC_ACC_HOR", "MPC_ACC_UP_MAX", "MPC_ACC_DOWN_MAX",
    "MPC_JERK_AUTO", "MPC_JERK_MAX", "MPC_YAWRAUTO_MAX", "MPC_YAWRAUTO_ACC", "MPC_TILTMAX_AIR", "MPC_THR_MIN",
    "MPC_THR_HOVER", "MPC_THR_MAX", "MPC_MANTHR_MIN", "MPC_VEL_MANUAL", "MPC_MAN_TILT_MAX", "MPC_MAN_Y_MAX",
    "MPC_MAN_Y_TAU", "MPC_HOLD_DZ", "MPC_XY_MAN_EXPO", "MPC_Z_MAN_EXPO", "MPC_YAW_EXPO", "MPC_HOLD_MAX_XY",
    "MPC_HOLD_MAX_Z", "MC_ROLLRATE_MAX", "MC_PITCHRATE_MAX", "MC_YAWRATE_MAX", "COM_OF_LOSS_T", "COM_OBL_RC_ACT",
    "COM_RC_LOSS_T", "NAV_RCL_ACT",
    # battery failsafes, failure injection and detection, the stream wall-clock cap (appended)
    "BAT_LOW_THR", "BAT_CRIT_THR", "BAT_EMERGEN_THR", "COM_LOW_BAT_ACT", "SYS_FAILURE_EN",
    "FD_FAIL_R", "FD_FAIL_P", "FD_FAIL_R_TTRI", "FD_FAIL_P_TTRI", "MAV_WALL_CAP",
    # geofence and return mode (appended)
    "GF_ACTION", "CBRK_FLIGHTTERM", "MC_ORBIT_RAD_MAX", "GF_MAX_HOR_DIST", "GF_MAX_VER_DIST", "RTL_RETURN_ALT", "RTL_DESCEND_ALT", "RTL_LAND_DELAY",
    "RTL_TYPE",
    # the flight log (appended)
    "SDLOG_MODE",
    # follow-me (appended)
    "FLW_TGT_HT", "FLW_TGT_DST", "FLW_TGT_FA", "FLW_TGT_RS", "FLW_TGT_ALT_M", "FLW_TGT_MAX_VEL",
)

# PX4's defaults and ranges (mc_pos_control, mc_att_control and commander parameter files), units as PX4's.
PX4_SPECS = {
    "MPC_XY_VEL_MAX": (12.0, 0.0, 20.0, "m/s"), "MPC_Z_VEL_MAX_UP": (3.0, 0.5, 8.0, "m/s"),
    "MPC_Z_VEL_MAX_DN": (1.5, 0.5, 4.0, "m/s"), "MPC_ACC_HOR": (3.0, 2.0, 15.0, "m/s^2"),
    "MPC_ACC_UP_MAX": (4.0, 2.0, 15.0, "m/s^2"), "MPC_ACC_DOWN_MAX": (3.0, 2.0, 15.0, "m/s^2"),
    "MPC_JERK_AUTO": (4.0, 1.0, 80.0, "m/s^3"), "MPC_JERK_MAX": (8.0, 0.5, 500.0, "m/s^3"),
    "MPC_YAWRAUTO_MAX": (60.0, 5.0, 360.0, "deg/s"), "MPC_YAWRAUTO_ACC": (20.0, 5.0, 360.0, "deg/s^2"),
    "MPC_TILTMAX_AIR": (45.0, 20.0, 89.0, "deg"), "MPC_THR_MIN": (0.12, 0.05, 0.5, "norm"),
    "MPC_THR_HOVER": (0.5, 0.1, 0.8, "norm"), "MPC_THR_MAX": (1.0, 0.0, 1.0, "norm"),
    "MPC_MANTHR_MIN": (0.08, 0.0, 1.0, "norm"), "MPC_VEL_MANUAL": (10.0, 3.0, 20.0, "m/s"),
    "MPC_MAN_TILT_MAX": (35.0, 1.0, 70.0, "deg"), "MPC_MAN_Y_MAX": (150.0, 0.0, 400.0, "deg/s"),
    "MPC_MAN_Y_TAU": (0.08, 0.0, 5.0, "s"), "MPC_HOLD_DZ": (0.1, 0.0, 1.0, ""),
    "MPC_XY_MAN_EXPO": (0.6, 0.0, 1.0, ""), "MPC_Z_MAN_EXPO": (0.6, 0.0, 1.0, ""), "MPC_YAW_EXPO": (0.6, 0.0, 1.0, ""),
    "MPC_HOLD_MAX_XY": (0.8, 0.0, 3.0, "m/s"), "MPC_HOLD_MAX_Z": (0.6, 0.0, 3.0, "m/s"),
    "MC_ROLLRATE_MAX": (220.0, 0.0, 1800.0, "deg/s"), "MC_PITCHRATE_MAX": (220.0, 0.0, 1800.0, "deg/s"),
    "MC_YAWRATE_MAX": (200.0, 0.0, 1800.0, "deg/s"), "COM_OF_LOSS_T": (1.0, 0.0, 60.0, "s"),
    "COM_RC_LOSS_T": (0.5, 0.0, 35.0, "s"),
}


@pytest.fixture
def table() -> ParameterTable:
    return ParameterTable.with_gains()


# --- names and index ---------------------------------------------------------------------------

def test_names_follow_the_scheme_are_short_unique_and_upper_case(table):
    assert table.names == EXPECTED_NAMES
    assert len(set(table.names)) == len(table.names)
    for name in table.names:
        assert len(name) <= MAX_NAME_LENGTH and name == name.upper() and name.isascii(), name


def test_index_is_stable_across_builds_and_consistent(table):
    other = ParameterTable.with_gains(controller="pid")
    assert other.names == table.names and len(table) == len(EXPECTED_NAMES)
    for i, name in enumerate(table.names):
        assert table.index_of(name) == i and table.name_at(i) == name
    with pytest.raises(IndexError):
        table.name_at(len(table))


def test_every_gain_field_of_every_controller_is_a_parameter_with_its_spec_range(table):
    prefixes = {"pid": "PID", "geometric": "GTC", "smc": "SMC", "hybrid": "HYB"}
    for controller, cls in GAIN_TYPES.items():
        fields = dataclasses.fields(cls)
        names = [n for n in table.names if n.startswith(prefixes[controller] + "_")]
        assert len(names) == len(fields)
        for name, f in zip(names, fields):
            spec = table.spec(name)
            assert spec.type is ParamType.REAL32
            assert (spec.low, spec.high) == (f.metadata["low"], f.metadata["high"])


def test_spec_rejects_a_long_or_lower_case_name():
    with pytest.raises(ValueError):
        ParamSpec(name="MIS_TAKEOFF_ALTITUDE", type=ParamType.REAL32, default=1.0, low=0.0, high=2.0)
    with pytest.raises(ValueError):
        ParamSpec(name="mis_alt", type=ParamType.REAL32, default=1.0, low=0.0, high=2.0)


# --- defaults ----------------------------------------------------------------------------------

def test_GIVEN_a_new_table_THEN_gains_for_equals_the_shipped_defaults(table):
    for controller in CONTROLLERS:
        assert table.gains_for(controller) == load_gains(controller)
    assert table.controller_name == "hybrid" and table.get("FCU_CONTROLLER") == 3
    assert table.gains_for() == load_gains("hybrid")


def test_defaults_of_the_mission_failsafe_and_sim_parameters(table):
    assert table.get("MIS_TAKEOFF_ALT") == 2.5
    assert table.get("MPC_XY_CRUISE") == 5.0
    assert table.get("MIS_DURATION") == 25.0
    assert table.get("NAV_ACC_RAD") == 2.0
    assert table.get("COM_DL_LOSS_T") == 10.0
    assert table.get("COM_DISARM_LAND") == 2.0
    assert isinstance(table.get("NAV_DLL_ACT"), int)
    assert table.forwarded_to_vehicle() == {"SIM_DIST_AMP": 0.0, "SIM_DIST_FREQ": 1.0}
    assert table.spec("FCU_CONTROLLER").on_ground_only
    assert table.spec("FCU_CONTROLLER").type is ParamType.INT32
    assert table.spec("MPC_XY_CRUISE").type is ParamType.REAL32


def test_follow_target_parameters_are_px4_s_and_what_mavsdk_reads(table):
    # GIVEN PX4's follow_target_params (FLW_TGT_HT and _DST have no maximum there: 100 m here, the cap of PX4's
    # RC adjustment) THEN the same types, defaults, ranges and units; MAVSDK's FollowMe reads these six
    expected = {
        "FLW_TGT_HT": (ParamType.REAL32, 8.0, 8.0, 100.0, "m"), "FLW_TGT_DST": (ParamType.REAL32, 8.0, 1.0, 100.0, "m"),
        "FLW_TGT_FA": (ParamType.REAL32, 180.0, -180.0, 180.0, "deg"), "FLW_TGT_RS": (ParamType.REAL32, 0.1, 0.0, 1.0, ""),
        "FLW_TGT_ALT_M": (ParamType.INT32, 0, 0, 2, ""), "FLW_TGT_MAX_VEL": (ParamType.REAL32, 5.0, 0.0, 20.0, "m/s"),
    }
    for name, (kind, default, low, high, unit) in expected.items():
        spec = table.spec(name)
        assert (spec.type, table.get(name), spec.low, spec.high, spec.unit) == (kind, default, low, high, unit), name
    # WHEN MAVSDK's minimum height is undercut THEN refused, the old value kept
    assert not table.set("FLW_TGT_HT", 5.0, on_ground=False).accepted and table.get("FLW_TGT_HT") == 8.0
    assert table.set("FLW_TGT_DST", 4.0, on_ground=False).accepted  # changed in flight too


def test_offboard_and_manual_parameters_have_px4_s_defaults_ranges_and_units(table):
    for name, (default, low, high, unit) in PX4_SPECS.items():
        spec = table.spec(name)
        assert (spec.type, table.get(name), spec.low, spec.high, spec.unit) == (ParamType.REAL32, default, low, high,
                                                                                 unit), name


def test_loss_actions_are_px4_s_enumerations(table):
    # COM_OBL_RC_ACT: 0 position, 1 altitude, 2 stabilized, 3 return, 4 land, 5 hold, 6 terminate, 7 disarm
    obl = table.spec("COM_OBL_RC_ACT")
    assert table.get("COM_OBL_RC_ACT") == 0 and obl.allowed_values == tuple(range(8))
    assert obl.choices[:6] == ("position", "altitude", "stabilized", "return", "land", "hold")
    # NAV_RCL_ACT: PX4's values have a gap (no 0 and no 4); the default is return
    rcl = table.spec("NAV_RCL_ACT")
    assert table.get("NAV_RCL_ACT") == 2 and rcl.allowed_values == (1, 2, 3, 5, 6)
    assert rcl.describe_range().startswith("1 hold, 2 return, 3 land, 5 terminate")


@pytest.mark.parametrize("value", [0, 4, 7, 2.5])
def test_a_value_in_the_gap_of_a_sparse_enumeration_is_refused(table, value):
    result = table.set("NAV_RCL_ACT", value, on_ground=True)
    assert not result.accepted and result.value == 2 and "1 hold" in result.reason


def test_every_value_of_a_sparse_enumeration_is_accepted(table):
    for value in (1, 2, 3, 5, 6):
        assert table.set("NAV_RCL_ACT", value, on_ground=False).accepted and table.get("NAV_RCL_ACT") == value


def test_a_sparse_enumeration_must_hold_its_default_and_ascend():
    with pytest.raises(ValueError, match="enum_values"):
        ParamSpec(name="X_ACT", type=ParamType.INT32, default=2, low=1, high=5, choices=("a", "b"),
                  enum_values=(1, 5))
    with pytest.raises(ValueError, match="enum_values"):
        ParamSpec(name="X_ACT", type=ParamType.INT32, default=1, low=1, high=5, choices=("a", "b"),
                  enum_values=(5, 1))


def test_table_built_from_given_starting_gains():
    pid = dataclasses.replace(load_gains("pid"), kp_xy=3.0)
    table = ParameterTable.with_gains({"pid": pid}, controller="pid")
    assert table.get("PID_KP_XY") == 3.0 and table.gains_for() == pid
    assert table.gains_for("geometric") == load_gains("geometric")


# --- set ---------------------------------------------------------------------------------------

def test_WHEN_a_valid_value_is_set_THEN_it_is_accepted_and_in_force(table):
    result = table.set("MIS_TAKEOFF_ALT", 10, on_ground=False)
    assert result.accepted and result.value == 10.0 and result.reason == ""
    assert table.get("MIS_TAKEOFF_ALT") == 10.0
    assert table.set("PID_KP_XY", 12.5, on_ground=False).accepted
    assert table.gains_for("pid").kp_xy == 12.5
    assert table.set("SIM_DIST_AMP", 3.0, on_ground=False).accepted
    assert table.forwarded_to_vehicle()["SIM_DIST_AMP"] == 3.0


@pytest.mark.parametrize(("name", "value"), [
    ("MIS_TAKEOFF_ALT", 0.4),  # below the range
    ("MIS_TAKEOFF_ALT", 100.5),  # above
    ("NAV_ACC_RAD", -1.0),
    ("SIM_DIST_FREQ", 21.0),
    ("MIS_TAKEOFF_ALT", "5"),  # wrong type
    ("MIS_TAKEOFF_ALT", None),
    ("MIS_TAKEOFF_ALT", True),
    ("MIS_TAKEOFF_ALT", math.nan),
    ("MIS_TAKEOFF_ALT", math.inf),
    ("PID_KP_XY", -math.inf),
    ("NAV_DLL_ACT", 1.5),  # INT32 must be integral
    ("NAV_DLL_ACT", 4),
    ("FCU_CONTROLLER", -1),
    ("FCU_CONTROLLER", math.nan),
])
def test_WHEN_a_bad_value_is_set_THEN_it_is_refused_with_the_old_value_and_a_reason(table, name, value):
    old = table.get(name)
    result = table.set(name, value, on_ground=True)
    assert not result.accepted and result.value == old and table.get(name) == old
    assert result.reason.startswith(name) and len(result.reason) > len(name) + 5


def test_unknown_parameter_is_refused(table):
    before = table.snapshot()
    result = table.set("NO_SUCH_PARAM", 1.0, on_ground=True)
    assert not result.accepted and "unknown" in result.reason
    assert table.snapshot() == before


def test_INT32_accepts_an_integral_float_and_stores_an_int(table):
    result = table.set("NAV_DLL_ACT", 2.0, on_ground=False)
    assert result.accepted and result.value == 2 and isinstance(table.get("NAV_DLL_ACT"), int)


def test_controller_switch_only_on_the_ground(table):
    refused = table.set("FCU_CONTROLLER", 0, on_ground=False)
    assert not refused.accepted and refused.value == 3 and "ground" in refused.reason
    assert table.controller_name == "hybrid"
    assert table.set("FCU_CONTROLLER", 3, on_ground=False).accepted  # re-sending the value in force is fine
    assert table.set("FCU_CONTROLLER", 1, on_ground=True).accepted
    assert table.controller_name == "geometric" and table.gains_for() == load_gains("geometric")


@pytest.mark.parametrize(("c", "k"), [("HYB_C_POS", "HYB_K_POS"), ("HYB_C_ATT", "HYB_K_ATT")])
def test_hybrid_set_breaking_C_greater_than_K_is_refused(table, c, k):
    assert table.set(c, 20.0, on_ground=True).accepted
    for name, value in ((k, 20.0), (k, 25.0)):  # K == C, K > C
        old = table.get(name)
        result = table.set(name, value, on_ground=True)
        assert not result.accepted and result.value == old and table.get(name) == old
        assert f"{c} > {k}" in result.reason
    assert table.set(k, 19.0, on_ground=True).accepted
    for value in (19.0, 18.0):  # C == K, C < K
        result = table.set(c, value, on_ground=True)
        assert not result.accepted and result.value == 20.0 and f"{c} > {k}" in result.reason
    assert table.set(c, 19.5, on_ground=False).accepted  # gains may change in the air
    assert table.set("SMC_K_POS", table.get("SMC_C_POS") + 1.0, on_ground=True).accepted  # not a rule of the SMC


def test_float32_round_trip_is_accepted(table):
    result = table.set("NAV_ACC_RAD", 0.1, on_ground=True)
    assert result.accepted and result.value == to_float32(0.1) != 0.1
    # a ground station echoing the value it read (float32) back is accepted unchanged
    wire = to_float32(table.get("HYB_C_POS"))
    assert table.set("HYB_C_POS", wire, on_ground=True).accepted
    assert to_float32(table.get("HYB_C_POS")) == wire


def test_a_bound_sent_as_float32_is_accepted_and_kept_in_range(table):
    low = table.spec("SMC_C_POS").low  # 0.01: float32(0.01) < 0.01
    assert to_float32(low) < low
    result = table.set("SMC_C_POS", to_float32(low), on_ground=True)
    assert result.accepted and result.value == low
    assert table.set("NAV_ACC_RAD", to_float32(0.05), on_ground=True).accepted


@settings(max_examples=200, deadline=None)
@given(name=st.sampled_from(EXPECTED_NAMES),
       value=st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10, 10**5)))
def test_any_set_either_takes_a_value_in_range_or_changes_nothing(name, value):
    table = ParameterTable.with_gains()
    before = table.snapshot()
    spec = table.spec(name)
    result = table.set(name, value, on_ground=True)
    if result.accepted:
        assert spec.low <= table.get(name) <= spec.high and result.value == table.get(name)
        assert to_float32(result.value) == to_float32(value)
        assert {n: v for n, v in table.snapshot().items() if n != name} == {n: v for n, v in before.items() if n != name}
    else:
        assert table.snapshot() == before and result.value == before[name] and result.reason


# --- snapshot / restore ------------------------------------------------------------------------

def test_snapshot_restore_round_trip(table):
    table.set("MIS_TAKEOFF_ALT", 7.0, on_ground=True)
    table.set("FCU_CONTROLLER", 0, on_ground=True)
    fresh = ParameterTable.with_gains()
    assert fresh.restore(table.snapshot()) == []
    assert fresh.snapshot() == table.snapshot() and fresh.controller_name == "pid"


def test_restore_keeps_defaults_for_unknown_invalid_and_constraint_breaking_entries(table):
    defaults = table.snapshot()
    warnings = table.restore({
        "OLD_PARAM": 1.0, "MIS_TAKEOFF_ALT": 500.0, "NAV_DLL_ACT": "rtl", "MPC_XY_CRUISE": 8.0,
        "HYB_K_POS": 99.0,  # above HYB_C_POS: breaks C > K
    })
    assert len(warnings) == 4
    for word in ("OLD_PARAM", "MIS_TAKEOFF_ALT", "NAV_DLL_ACT", "HYB_K_POS"):
        assert any(w.startswith(word) for w in warnings), word
    assert table.get("MPC_XY_CRUISE") == 8.0
    assert {n: v for n, v in table.snapshot().items() if n != "MPC_XY_CRUISE"} == {
        n: v for n, v in defaults.items() if n != "MPC_XY_CRUISE"}


def test_restore_accepts_a_consistent_hybrid_pair_in_any_order(table):
    assert table.restore({"HYB_K_POS": 6.0, "HYB_C_POS": 7.0}) == []
    assert (table.get("HYB_C_POS"), table.get("HYB_K_POS")) == (7.0, 6.0)


# --- the file ----------------------------------------------------------------------------------

def test_save_load_round_trip_is_exact(tmp_path, table):
    path = tmp_path / "params.json"
    table.set("MIS_DURATION", 40.0, on_ground=True)
    storage.save_params(path, table.snapshot())
    loaded = storage.load_params(path)
    assert loaded == table.snapshot() and list(loaded) == list(table.names)
    fresh = ParameterTable.with_gains()
    assert storage.load_params_into(fresh, path) == []
    assert fresh.snapshot() == table.snapshot()
    assert fresh.gains_for("hybrid") == load_gains("hybrid")  # float64 survives the file bit for bit
    assert [p.name for p in tmp_path.iterdir()] == ["params.json"]  # no temporary file left


def test_missing_file_loads_as_empty(tmp_path):
    assert storage.load_params(tmp_path / "none.json") == {}
    table = ParameterTable.with_gains()
    assert storage.load_params_into(table, tmp_path / "none.json") == []


@pytest.mark.parametrize("content", [
    b'{"format": "quadsitl-params", "version": 1, "values": {"MIS_TAK',  # half written
    b"\x00\x00\x00\x00",
    b"",
    b"[1, 2]",
    b'{"format": "quadsitl-params", "version": 1, "values": [1]}',
    b'{"format": "quadsitl-params", "version": 99, "values": {}}',
])
def test_corrupt_file_gives_a_clear_error_naming_the_file(tmp_path, content):
    path = tmp_path / "params.json"
    path.write_bytes(content)
    with pytest.raises(storage.StoreError, match="params.json"):
        storage.load_params(path)


def test_unsavable_values_never_replace_a_good_file(tmp_path):
    path = tmp_path / "params.json"
    storage.save_params(path, {"MIS_TAKEOFF_ALT": 2.5})
    for bad in ({"MIS_TAKEOFF_ALT": math.nan}, {"MIS_TAKEOFF_ALT": "x"}):
        with pytest.raises((ValueError, TypeError)):
            storage.save_params(path, bad)
    assert storage.load_params(path) == {"MIS_TAKEOFF_ALT": 2.5}
    assert [p.name for p in tmp_path.iterdir()] == ["params.json"]


def test_load_into_reports_bad_entries_with_the_file_name(tmp_path, table):
    path = tmp_path / "params.json"
    storage.save_params(path, {"MIS_TAKEOFF_ALT": 1000.0, "GONE": 1})
    warnings = storage.load_params_into(table, path)
    assert len(warnings) == 2 and all(str(path) in w for w in warnings)
    assert table.get("MIS_TAKEOFF_ALT") == 2.5


# The child saves a complete table in a tight loop; every value is derived from one counter so a
# half-updated or mixed file would show.
_WRITER = """
import json, sys
from fcu.storage import save_params
path, base, start = sys.argv[1], json.loads(sys.argv[2]), int(sys.argv[3])
i = start
while True:
    values = dict(base, MIS_DURATION=float(i % 3600), MIS_TAKEOFF_ALT=0.5 + (i % 3600) % 99, NAV_DLL_ACT=i % 4)
    save_params(path, values)
    if i == start:
        print("ready", flush=True)
    i += 1
"""


def _assert_complete_and_consistent(path: Path, names: tuple[str, ...]) -> None:
    values = storage.load_params(path)
    assert list(values) == list(names)
    assert values["MIS_TAKEOFF_ALT"] == 0.5 + values["MIS_DURATION"] % 99
    assert values["NAV_DLL_ACT"] == int(values["MIS_DURATION"]) % 4  # 4 divides 3600
    fresh = ParameterTable.with_gains()
    assert fresh.restore(values) == []


def test_kill_9_during_saves_never_leaves_a_corrupt_file(tmp_path):
    table = ParameterTable.with_gains()
    path = tmp_path / "params.json"
    base = json.dumps(table.snapshot())
    rng = random.Random(20240611)
    deadline = time.monotonic() + 12.0
    kills = 0
    for round_ in range(20):
        if time.monotonic() > deadline:
            break
        proc = subprocess.Popen([sys.executable, "-c", _WRITER, str(path), base, str(round_ * 1_000_003)],
                                cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            line = proc.stdout.readline()  # the first save of this child is complete
            assert line.strip() == "ready", proc.stderr.read() if proc.poll() is not None else line
            time.sleep(rng.uniform(0.0, 0.05))  # the sleep is the test: a kill somewhere in its loop
            proc.kill()  # SIGKILL on POSIX
            proc.wait(timeout=5)
            kills += 1
        finally:
            if proc.poll() is None:
                proc.kill()
            proc.wait(timeout=5)
            proc.stdout.close()
            proc.stderr.close()
        _assert_complete_and_consistent(path, table.names)
    assert kills >= 10
