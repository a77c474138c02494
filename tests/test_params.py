"""Parameter table, store and protocol, driven with real pymavlink frames (packed and parsed)."""
import os
import struct

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mavlink_bridge.params import (INS_EKF_OPTIONS, INT32, PARAMETERS, REAL32, ParameterStore, ParamProtocol, SetOutcome,
                                   FTP_OPCODE_NAK, FTP_ERR_FILE_NOT_FOUND, FTP_ERR_UNKNOWN_COMMAND)

GCS = (255, 190)  # QGroundControl's system/component


def wire(msg, src=GCS):
    """Pack as `src` and parse back: the handler sees exactly what a socket would deliver."""
    sender = mavlink.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
    buf = msg.pack(sender)
    parsed = mavlink.MAVLink(None).parse_buffer(bytearray(buf))
    assert len(parsed) == 1, f"want one frame, got {parsed}"
    return parsed[0]


def vehicle_out(replies):
    """Replies as they arrive at the GCS (packed by system 1 component 1)."""
    return [wire(r, src=(1, 1)) for r in replies]


@pytest.fixture
def proto():
    return ParamProtocol(ParameterStore())


def test_table_is_declared_once_and_complete():
    names = [p.name for p in PARAMETERS]
    assert len(names) == len(set(names))
    for p in PARAMETERS:
        assert len(p.name) <= 16 and p.type in (REAL32, INT32) and p.min <= p.default <= p.max and p.unit is not None
    for wanted in ("EKF_GPS_H_NOISE", "EKF_GPS_V_NOISE", "EKF_BARO_NOISE", "EKF_ACC_NOISE", "EKF_GYR_NOISE",
                   "CTRL_TYPE", "WPNAV_SPEED", "WPNAV_SPEED_UP", "WPNAV_SPEED_DN", "LAND_SPEED", "RTL_ALT",
                   "TKOFF_ALT", "FS_EKF_TIMEOUT", "FS_GCS_TIMEOUT", "BATT_CAPACITY", "SYSID_THISMAV"):
        assert wanted in names, f"want {wanted} in the table"
    assert sum(n.startswith("LQR_Q_") for n in names) == 12 and sum(n.startswith("LQR_R_") for n in names) == 4
    # QGC reads the armed state elsewhere when ARMING_REQUIRE is 0 (MAVLINK.md): the vehicle always
    # requires arming, so the table publishes no ARMING_REQUIRE at all (one that could be 0 would mislead).
    assert "ARMING_REQUIRE" not in names


def test_defaults_match_the_code_that_uses_them():
    """Change detection: the table's defaults are the seed's weights and the estimator's noises."""
    from flight.lqr import SEED_INPUT_WEIGHT, SEED_STATE_WEIGHT
    from flight.tracking import TrackingSettings
    import inspect
    from estimator.ins_ekf import InsEkf
    s = ParameterStore()
    q = [s.get(p.name) for p in PARAMETERS if p.name.startswith("LQR_Q_")]
    r = [s.get(p.name) for p in PARAMETERS if p.name.startswith("LQR_R_")]
    assert tuple(q) == SEED_STATE_WEIGHT and tuple(r) == SEED_INPUT_WEIGHT
    t = TrackingSettings()
    assert (s["TRK_KP_XY"], s["TRK_KD_XY"], s["TRK_KI_XY"], s["TRK_KP_Z"], s["TRK_KD_Z"], s["TRK_KI_Z"]) == \
        (t.pos_gain_xy, t.vel_gain_xy, t.int_gain_xy, t.pos_gain_z, t.vel_gain_z, t.int_gain_z)
    d = {k: v.default for k, v in inspect.signature(InsEkf.__init__).parameters.items()}
    for name, arg in (("EKF_GPS_H_NOISE", "gnss_hpos_noise_m"), ("EKF_GPS_V_NOISE", "gnss_vpos_noise_m"),
                      ("EKF_GPS_VEL_NSE", "gnss_vel_noise_m_s"), ("EKF_BARO_NOISE", "baro_noise_pa"),
                      ("EKF_ACC_NOISE", "accel_noise_density"), ("EKF_GYR_NOISE", "gyro_noise_density")):
        assert s[name] == pytest.approx(d[arg], rel=1e-12), f"{name}: want {d[arg]}, got {s[name]}"
        assert INS_EKF_OPTIONS[name] == arg  # the mapping the estimator process reads its noises with
    assert s.si("WPNAV_SPEED") == pytest.approx(5.0) and s.si("RTL_ALT") == pytest.approx(15.0)


def test_full_download_has_every_index_once_with_the_right_count(proto):
    replies = vehicle_out(proto.handle(wire(mavlink.MAVLink_param_request_list_message(1, 0))))
    n = len(PARAMETERS)
    assert [m.get_type() for m in replies] == ["PARAM_VALUE"] * n
    assert sorted(m.param_index for m in replies) == list(range(n))
    assert {m.param_count for m in replies} == {n}
    got = {m.param_id: (m.param_value, m.param_type) for m in replies}
    for p in PARAMETERS:  # names survive the 16-char field; INT32 travels as a plain cast
        assert got[p.name] == (pytest.approx(p.default, rel=1e-6), p.type)
    assert got["SYSID_THISMAV"] == (1.0, INT32)


def test_read_by_name_and_by_index(proto):
    by_name = vehicle_out(proto.handle(wire(mavlink.MAVLink_param_request_read_message(1, 1, b"FS_GCS_TIMEOUT", -1))))
    assert len(by_name) == 1 and by_name[0].param_id == "FS_GCS_TIMEOUT" and by_name[0].param_value == 5.0
    idx = by_name[0].param_index
    by_index = vehicle_out(proto.handle(wire(mavlink.MAVLink_param_request_read_message(1, 1, b"", idx))))
    assert by_index[0].param_id == "FS_GCS_TIMEOUT" and by_index[0].param_index == idx
    assert proto.handle(wire(mavlink.MAVLink_param_request_read_message(1, 1, b"NO_SUCH", -1))) == []
    assert proto.handle(wire(mavlink.MAVLink_param_request_read_message(1, 1, b"", len(PARAMETERS)))) == []
    # addressed to another system: not ours to answer
    assert proto.handle(wire(mavlink.MAVLink_param_request_list_message(2, 0))) == []


def _set(proto, name, value, ptype=REAL32):
    return vehicle_out(proto.handle(wire(mavlink.MAVLink_param_set_message(1, 1, name.encode(), value, ptype))))


def test_set_in_range_applies_live_and_echoes(proto):
    seen = []
    proto.store.on_change(lambda n, v: seen.append((n, v)), "WPNAV_SPEED")
    replies = _set(proto, "WPNAV_SPEED", 800.0)
    assert [m.get_type() for m in replies] == ["PARAM_VALUE"]
    assert replies[0].param_id == "WPNAV_SPEED" and replies[0].param_value == 800.0
    assert proto.store.si("WPNAV_SPEED") == pytest.approx(8.0) and seen == [("WPNAV_SPEED", 800.0)]


@pytest.mark.parametrize("value, words", [(5000.0, ["5000", "20", "2000"]), (float("nan"), ["nan", "20", "2000"])])
def test_set_refused_echoes_the_old_value_and_says_why(proto, value, words):
    seen = []
    proto.store.on_change(lambda n, v: seen.append(n))
    replies = _set(proto, "WPNAV_SPEED", value)
    assert [m.get_type() for m in replies] == ["PARAM_VALUE", "STATUSTEXT"]
    assert replies[0].param_value == 500.0 and proto.store["WPNAV_SPEED"] == 500.0 and seen == []
    text = replies[1].text
    for w in ["WPNAV_SPEED", *words]:
        assert w in text, f"want {w!r} in STATUSTEXT, got {text!r}"


def test_set_unknown_name_is_reported_and_changes_nothing(proto):
    before = proto.store.items()
    replies = _set(proto, "NO_SUCH_PARAM", 1.0)
    assert [m.get_type() for m in replies] == ["STATUSTEXT"] and "NO_SUCH_PARAM" in replies[0].text
    assert proto.store.items() == before


def test_set_integer_parameter_with_the_wrong_type(proto):
    # A client may send REAL32 for an INT32 parameter: an integral value is cast, the echo says INT32.
    replies = _set(proto, "BATT_CAPACITY", 2200.0, ptype=REAL32)
    assert replies[0].param_value == 2200.0 and replies[0].param_type == INT32
    assert proto.store["BATT_CAPACITY"] == 2200 and isinstance(proto.store["BATT_CAPACITY"], int)
    replies = _set(proto, "BATT_CAPACITY", 2200.5, ptype=INT32)
    assert [m.get_type() for m in replies] == ["PARAM_VALUE", "STATUSTEXT"]
    assert replies[0].param_value == 2200.0 and "integer" in replies[1].text


def test_read_only_parameter_is_refused(proto):
    replies = _set(proto, "SYSID_THISMAV", 7.0, ptype=INT32)
    assert replies[0].param_value == 1.0 and "read-only" in replies[1].text
    assert proto.store.set("SYSID_THISMAV", 7).outcome is SetOutcome.READ_ONLY


def test_store_messages_name_parameter_value_and_range():
    r = ParameterStore().set("FS_EKF_TIMEOUT", 9.0)
    assert r.outcome is SetOutcome.OUT_OF_RANGE and r.value == 0.5
    assert "FS_EKF_TIMEOUT" in r.message and "9" in r.message and "[0.1, 5] s" in r.message
    for bad in (float("nan"), float("inf"), "abc"):
        r = ParameterStore().set("FS_EKF_TIMEOUT", bad)
        assert r.outcome is SetOutcome.NOT_A_NUMBER and r.value == 0.5, f"{bad!r}: got {r}"
    with pytest.raises(KeyError, match="NOPE"):
        ParameterStore().get("NOPE")


def test_persistence_round_trip(tmp_path):
    path = tmp_path / "params.txt"
    a = ParameterStore(path=path)
    assert a.load_report.applied == [] and not path.exists()
    assert a.set("RTL_ALT", 3000).ok and a.set("CTRL_TYPE", 0).ok and a.set("EKF_ACC_NOISE", 2.5e-3).ok
    assert path.exists() and not [f for f in os.listdir(tmp_path) if f.endswith(".tmp")]
    b = ParameterStore(path=path)
    assert b.load_report.problems() == []
    assert b.items() == a.items()
    assert b["EKF_ACC_NOISE"] == 2.5e-3 and b["CTRL_TYPE"] == 0 and isinstance(b["CTRL_TYPE"], int)


def test_corrupt_file_is_reported_and_the_rest_still_loads(tmp_path):
    path = tmp_path / "params.txt"
    path.write_bytes(b"RTL_ALT=2500\nthis line is junk\nOLD_PARAM=3\nWPNAV_SPEED=abc\nLAND_SPEED=1e9\n"
                     b"FS_GCS_TIMEOUT=nan\n\xff\xfe\x00garbage\nTKOFF_ALT=12.5\n")
    s = ParameterStore(path=path)
    rep = s.load_report
    assert rep.applied == ["RTL_ALT", "TKOFF_ALT"] and rep.unknown == ["OLD_PARAM"]
    assert len(rep.rejected) == 5, rep.rejected
    problems = "\n".join(rep.problems())
    for word in ("OLD_PARAM", "WPNAV_SPEED", "LAND_SPEED", "FS_GCS_TIMEOUT", "junk"):
        assert word in problems
    assert s["RTL_ALT"] == 2500 and s["TKOFF_ALT"] == 12.5
    assert s["WPNAV_SPEED"] == 500 and s["LAND_SPEED"] == 50 and s["FS_GCS_TIMEOUT"] == 5.0


def _ftp(opcode, seq=7, session=0):
    header = struct.pack("<HBBBBBBI", seq, session, opcode, 0, 0, 0, 0, 0)
    payload = header + b"@PARAM/param.pck\x00"
    return wire(mavlink.MAVLink_file_transfer_protocol_message(0, 1, 1, list(payload + bytes(251 - len(payload)))),
                src=(255, 230))  # MAVProxy


@pytest.mark.parametrize("opcode, error", [(4, FTP_ERR_FILE_NOT_FOUND), (3, FTP_ERR_FILE_NOT_FOUND),
                                           (15, FTP_ERR_UNKNOWN_COMMAND), (2, FTP_ERR_UNKNOWN_COMMAND)])
def test_ftp_is_refused_with_a_nak_so_mavproxy_falls_back(proto, opcode, error):
    replies = vehicle_out(proto.handle(_ftp(opcode)))
    assert len(replies) == 1 and replies[0].get_type() == "FILE_TRANSFER_PROTOCOL"
    r = replies[0]
    assert (r.target_system, r.target_component) == (255, 230)
    seq, session, op, size, req_op = struct.unpack_from("<HBBBB", bytes(r.payload), 0)
    assert (seq, op, size, req_op, r.payload[12]) == (8, FTP_OPCODE_NAK, 1, opcode, error)
    assert proto.handle(_ftp(FTP_OPCODE_NAK)) == []  # never answer a reply


def test_a_file_keeps_the_lines_of_parameters_that_are_not_ours(tmp_path):
    """The vehicle and the estimator share one --params file: the vehicle's saves (after a
    PARAM_SET) keep the lines of a filter's parameters it does not know, and the load says so."""
    from mavlink_bridge.params import PARAMETERS
    path = tmp_path / "f.parm"
    path.write_text("MYF_GPS_NOISE=3.5\nWPNAV_SPEED=300\n")
    store = ParameterStore(PARAMETERS, path=path)
    assert store.get("WPNAV_SPEED") == 300 and store.load_report.unknown == ["MYF_GPS_NOISE"]
    assert "MYF_GPS_NOISE not used here (kept in the file" in store.load_report.problems()[0]
    assert store.load_report.problems(ignore={"MYF_GPS_NOISE"}) == []
    assert store.set("WPNAV_SPEED", 400).ok  # autosaved
    text = path.read_text()
    assert "MYF_GPS_NOISE=3.5" in text and "WPNAV_SPEED=400" in text
