"""quadsitl telemetry-log IN.tlog OUT.tlog: a flight of this project as a ground station would have
recorded it from an ArduPilot vehicle over a telemetry radio.

The tlogs `quadsitl fly` writes hold every sensor sample at 100 Hz and the truth; the tlogs users
have hold what an autopilot streams to its ground station: the IMU as RAW_IMU (and SCALED_IMU2,
SCALED_IMU3 for the second and third IMU) at a few hertz, GPS_RAW_INT, SCALED_PRESSURE, the
autopilot's ATTITUDE and GLOBAL_POSITION_INT, its HEARTBEATs, and from ArduPilot's SITL its
simulator's state (SIMSTATE, which has no altitude, or SIM_STATE). This writes the second kind
from the first, so that replay can be tested against truth on logs of that shape:

- every stream at `rate_hz` (the sensors' samples of that instant, decimated; the IMU's second
  and third instances are the first's samples with a constant accelerometer and gyro offset, so
  that a test can tell which one a filter used), GPS_RAW_INT at most at 5 Hz with `time_usec` in
  UNIX time (as modern ArduPilot sends it), the others on the boot clock (sim time);
- ArduPilot's units (RAW_IMU in mG, mrad/s, mgauss), all frames from system 1 component 1;
- tlog stamps of a radio link: a UNIX base plus sim time plus a latency drawn uniformly in
  `latency_s` (seeded), records in arrival order.
"""
from __future__ import annotations

import argparse
import sys

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mavlink_bridge.tlog import TlogReader, TlogWriter
from quadmodel.rotation import quat_to_euler

SIM_COMPONENT, VEHICLE_COMPONENT = 25, 1
UNIX_BASE_US = 1_766_000_000_000_000  # 2025-12-17: the boot of the simulated autopilot
IMU_OFFSETS = {  # (accel m/s^2 body x, gyro rad/s body z) added to IMU 1's samples
    1: (0.0, 0.0), 2: (0.4, 0.02), 3: (-0.4, -0.02)}
TRUTH_KINDS = ("simstate", "sim_state", "hil_state_quaternion", "none")
G0 = 9.80665


def _imu_messages(m, instances: int) -> list:
    """RAW_IMU (and SCALED_IMU2, SCALED_IMU3) from a HIGHRES_IMU, in ArduPilot's units."""
    out = []
    for k in range(1, instances + 1):
        da, dg = IMU_OFFSETS[k]
        acc = [int(round((a + (da if i == 0 else 0.0)) / G0 * 1000)) for i, a in enumerate((m.xacc, m.yacc, m.zacc))]
        gyr = [int(round((g + (dg if i == 2 else 0.0)) * 1000)) for i, g in enumerate((m.xgyro, m.ygyro, m.zgyro))]
        mag = [int(round(b * 1000)) for b in (m.xmag, m.ymag, m.zmag)]  # gauss -> mgauss
        if k == 1:
            out.append(mavlink.MAVLink_raw_imu_message(m.time_usec, *acc, *gyr, *mag, 0, 2500))
        else:
            cls = mavlink.MAVLink_scaled_imu2_message if k == 2 else mavlink.MAVLink_scaled_imu3_message
            out.append(cls(m.time_usec // 1000, *acc, *gyr, *mag, 2500))
    return out


def _truth_message(m, kind: str):
    """The simulator's HIL_STATE_QUATERNION as `kind`."""
    if kind == "hil_state_quaternion":
        return mavlink.MAVLink_hil_state_quaternion_message(
            m.time_usec, m.attitude_quaternion, m.rollspeed, m.pitchspeed, m.yawspeed, m.lat, m.lon, m.alt,
            m.vx, m.vy, m.vz, 0, 0, m.xacc, m.yacc, m.zacc)
    roll, pitch, yaw = quat_to_euler(m.attitude_quaternion)
    if kind == "simstate":
        return mavlink.MAVLink_simstate_message(roll, pitch, yaw, 0.0, 0.0, 0.0, m.rollspeed, m.pitchspeed,
                                                m.yawspeed, m.lat, m.lon)
    q = m.attitude_quaternion
    return mavlink.MAVLink_sim_state_message(
        q[0], q[1], q[2], q[3], roll, pitch, yaw, 0.0, 0.0, 0.0, m.rollspeed, m.pitchspeed, m.yawspeed,
        m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3, 0.0, 0.0, m.vx * 0.01, m.vy * 0.01, m.vz * 0.01, m.lat, m.lon)


def write_telemetry_log(src: str, dst: str, rate_hz: float = 4.0, imus: int = 1, truth: str = "simstate",
                        latency_s: tuple = (0.02, 0.25), seed: int = 0) -> dict:
    """Write `dst` from the `quadsitl fly` tlog `src` (see the module's docstring); message counts."""
    if not 0.5 <= rate_hz <= 50.0:
        raise ValueError(f"rate_hz must be in [0.5, 50] Hz, got {rate_hz}")
    if imus not in (0, 1, 2, 3):
        raise ValueError(f"imus must be 0-3, got {imus}")
    if truth not in TRUTH_KINDS:
        raise ValueError(f"truth must be one of {', '.join(TRUTH_KINDS)}, got {truth!r}")
    period_us = int(round(1e6 / rate_hz))
    gps_period_us = max(period_us, 200_000)
    rng = np.random.default_rng(seed)
    due: dict = {}  # stream -> next own time due
    out = []  # (stamp, order, message)

    def take(stream: str, t_us: int, msgs, period: int) -> None:
        nxt = due.get(stream)
        if nxt is not None and t_us < nxt:
            return
        due[stream] = (t_us // period + 1) * period
        for msg in msgs:
            lat = rng.uniform(*latency_s)
            out.append((UNIX_BASE_US + t_us + int(lat * 1e6), len(out), msg))

    for _, m in TlogReader(src).messages():
        t, comp = m.get_type(), m.get_srcComponent()
        if comp == SIM_COMPONENT:
            if t == "HIGHRES_IMU" and imus:
                take("imu", m.time_usec, _imu_messages(m, imus), period_us)
            elif t == "GPS_RAW_INT":
                msg = mavlink.MAVLink_gps_raw_int_message(
                    UNIX_BASE_US + m.time_usec, m.fix_type, m.lat, m.lon, m.alt, m.eph, m.epv, m.vel, m.cog,
                    m.satellites_visible, m.alt_ellipsoid, m.h_acc, m.v_acc, m.vel_acc, m.hdg_acc, m.yaw)
                take("gps", m.time_usec, [msg], gps_period_us)
            elif t == "SCALED_PRESSURE":
                take("baro", m.time_boot_ms * 1000, [m], period_us)
            elif t == "HIL_STATE_QUATERNION" and truth != "none":
                take("truth", m.time_usec, [_truth_message(m, truth)], period_us)
        elif comp == VEHICLE_COMPONENT:
            if t in ("ATTITUDE", "GLOBAL_POSITION_INT"):
                take(t, m.time_boot_ms * 1000, [m], period_us)
            elif t == "HEARTBEAT" and m.get_srcSystem() == 1:
                last = out[-1][0] - UNIX_BASE_US if out else 0
                out.append((UNIX_BASE_US + last + 1, len(out), m))
    out.sort(key=lambda r: (r[0], r[1]))
    mav = mavlink.MAVLink(None, 1, VEHICLE_COMPONENT)
    counts: dict = {}
    with TlogWriter(dst) as w:
        for stamp, _, msg in out:
            w.write_frames([msg.pack(mav)], t_us=stamp)
            counts[msg.get_type()] = counts.get(msg.get_type(), 0) + 1
    return counts


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="quadsitl telemetry-log", description=(
        "Write a `quadsitl fly` tlog as a ground station would have recorded it from an ArduPilot vehicle over a "
        "telemetry radio: streams at a few hertz, RAW_IMU / SCALED_IMU2 / SCALED_IMU3, GPS time in UNIX time, "
        "the simulator's truth as ArduPilot SITL's SIMSTATE (or SIM_STATE), radio latency in the tlog stamps."))
    p.add_argument("tlog", help="a tlog of `quadsitl fly` (with the simulator's 100 Hz sensors and truth)")
    p.add_argument("out", help="the telemetry-rate tlog to write")
    p.add_argument("--rate", type=float, default=4.0, metavar="HZ", help="stream rate (default 4 Hz; GPS at most 5)")
    p.add_argument("--imus", type=int, default=1, choices=(0, 1, 2, 3), help="IMU instances to write (default 1)")
    p.add_argument("--truth", choices=TRUTH_KINDS, default="simstate", help="the truth message (default simstate)")
    p.add_argument("--seed", type=int, default=0, help="seed of the latency draws (default 0)")
    args = p.parse_args(argv)
    try:
        counts = write_telemetry_log(args.tlog, args.out, args.rate, args.imus, args.truth, seed=args.seed)
    except (OSError, ValueError) as err:
        print(f"quadsitl telemetry-log: {err}", file=sys.stderr)
        return 2
    print(f"wrote {args.out}: " + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())))
    return 0
