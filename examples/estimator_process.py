#!/usr/bin/env python3
"""An estimator process of your own, outside the package: pymavlink, numpy and the standard library
only, so that it reads as the same thing would in C++ or Rust. It speaks the wire contract of
docs/external-estimator.md and takes the built-in estimator's place:

    quadsitl fly box --estimator external --estimator-command "python examples/estimator_process.py"
    quadsitl run --estimator external        # then start this script by hand, in another terminal

Where to listen and send comes from the environment `quadsitl run` gives its child (the defaults
are `quadsitl run`'s ports): QUADSITL_ESTIMATOR_ADDR (bind here), QUADSITL_SIM_ADDR (the
simulator: say HEARTBEAT to it, read its sensors) and QUADSITL_ESTIMATE_TO (send every estimate
here: the vehicle first, then any loggers).

The filter is deliberately plain:
- attitude: a Mahony complementary filter (gyro integrated, tilt pulled towards the measured
  specific force and heading towards the magnetometer, with the world field's declination);
- position: a linear Kalman filter, x = [p_ned (3) m, v_ned (3) m/s, baro offset m], predicted
  with the specific force rotated to NED plus gravity at every IMU sample, updated with the
  GNSS position and horizontal velocity (their noises from GPS_RAW_INT's own accuracies) and the
  barometric height (standard atmosphere about the first sample's pressure, plus the offset).
The NED origin is the first 3D fix; it is sent as GPS_GLOBAL_ORIGIN, and the scores are taken
about it.
"""
from __future__ import annotations

import math
import os
import signal
import socket
import sys
import time

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

SYSTEM, COMPONENT = 1, mavlink.MAV_COMP_ID_USER2  # the estimator's ids (component 26)
GRAVITY = 9.82  # m/s^2, the simulator's world
DECLINATION = math.atan2(1.6, 15.1)  # rad: the world's field (15.1, 1.6, 49.7) uT NED; a real one: WMM at the fix
ACCEL_NOISE = 0.5  # m/s^2, white, on the NED acceleration (attitude errors included)
BARO_NOISE = 0.5  # m
BARO_OFFSET_WALK = 0.05  # m/sqrt(s)
# The simulator's barometric formula (the report's constants, docs/external-estimator.md): a 5 % scale
# error, 0.5 m at 10 m, with the ISA's 288.15 K and 0.0065 K/m instead.
T_B, L_B, EXPONENT = 273.0, 0.0063, 8.3144598 * 0.0063 / (GRAVITY * 0.0289644)
KP, KI = 0.05, 0.0005  # Mahony gains, 1/s and 1/s^2: the gyro leads, the accelerometer and the magnetometer trim
WGS84_A, WGS84_E2 = 6378137.0, 6.69437999014e-3
IMU_ACC_GYRO_MAG = 0x1FF  # HIGHRES_IMU fields_updated bits of xacc..zmag


def address(text: str) -> tuple[str, int]:
    """"host:port" as the (IP, port) a datagram's sender is compared with."""
    host, _, port = text.strip().rpartition(":")
    try:
        return socket.gethostbyname(host), int(port)
    except (OSError, ValueError):
        raise SystemExit(f"estimator_process: {text!r} is not a host:port address") from None


class Mahony:
    """Attitude as a quaternion (w, x, y, z), body FRD -> NED."""

    def __init__(self) -> None:
        self.q = np.array([1.0, 0.0, 0.0, 0.0])
        self.bias = np.zeros(3)
        self.ready = False

    def dcm(self) -> np.ndarray:
        w, x, y, z = self.q
        return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                         [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                         [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])

    def euler(self) -> tuple[float, float, float]:
        w, x, y, z = self.q
        roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
        pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
        yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        return roll, pitch, yaw

    def align(self, accel: np.ndarray, mag: np.ndarray) -> None:
        """At rest: roll and pitch from the specific force, yaw from the magnetometer."""
        roll = math.atan2(-accel[1], -accel[2])
        pitch = math.atan2(accel[0], math.hypot(accel[1], accel[2]))
        cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
        mx = mag[0] * cp + mag[1] * sr * sp + mag[2] * cr * sp  # the field levelled
        my = mag[1] * cr - mag[2] * sr
        yaw = math.atan2(-my, mx) + DECLINATION
        cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
        cr, sr, cp, sp = math.cos(roll / 2), math.sin(roll / 2), math.cos(pitch / 2), math.sin(pitch / 2)
        self.q = np.array([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                           cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])
        self.ready = True

    def update(self, dt: float, gyro: np.ndarray, accel: np.ndarray, mag: np.ndarray) -> None:
        R = self.dcm()
        error = np.zeros(3)
        a = np.linalg.norm(accel)
        if 0.5 * GRAVITY < a < 1.5 * GRAVITY:  # the measured "up" against the estimated one
            error += np.cross(-accel / a, R[2])
        h = R @ mag  # the field in NED by the estimate: its heading against the declination
        if h[0] or h[1]:
            e_yaw = (DECLINATION - math.atan2(h[1], h[0]) + math.pi) % (2 * math.pi) - math.pi
            error += e_yaw * R[2]  # about the NED vertical, in body axes
        self.bias -= KI * dt * error
        w = gyro - self.bias + KP * error
        dq = 0.5 * dt * np.array([-self.q[1:] @ w, *(self.q[0] * w + np.cross(self.q[1:], w))])
        self.q = (self.q + dq) / np.linalg.norm(self.q + dq)


class PositionFilter:
    """x = [p_ned, v_ned, baro offset]: a linear Kalman filter."""

    def __init__(self) -> None:
        self.x = np.zeros(7)
        self.P = np.diag([100.0, 100.0, 100.0, 1.0, 1.0, 1.0, 100.0])
        self.origin = None  # (lat rad, lon rad, alt m) of the first 3D fix
        self.metres_per_rad = (0.0, 0.0)
        self.p0_pa = None
        self.last_fix_us = None

    def predict(self, dt: float, a_ned: np.ndarray) -> None:
        F = np.eye(7)
        F[0:3, 3:6] = dt * np.eye(3)
        self.x = F @ self.x
        self.x[0:3] += 0.5 * dt * dt * a_ned
        self.x[3:6] += dt * a_ned
        q = ACCEL_NOISE ** 2
        Q = np.zeros((7, 7))
        Q[0:3, 0:3] = q * dt ** 3 / 3 * np.eye(3)
        Q[0:3, 3:6] = Q[3:6, 0:3] = q * dt ** 2 / 2 * np.eye(3)
        Q[3:6, 3:6] = q * dt * np.eye(3)
        Q[6, 6] = BARO_OFFSET_WALK ** 2 * dt
        self.P = F @ self.P @ F.T + Q

    def update(self, H: np.ndarray, z: np.ndarray, R: np.ndarray, gate: float = 5.0) -> bool:
        y = z - H @ self.x
        S = H @ self.P @ H.T + R
        if y @ np.linalg.solve(S, y) > gate ** 2 * len(z):
            return False  # an outlier: left out
        K = self.P @ H.T @ np.linalg.inv(S)
        self.x = self.x + K @ y
        IKH = np.eye(7) - K @ H
        self.P = IKH @ self.P @ IKH.T + K @ R @ K.T  # Joseph form: stays symmetric and positive
        return True

    def gnss(self, m) -> None:
        if m.fix_type < 3:
            return
        lat, lon, alt = math.radians(m.lat * 1e-7), math.radians(m.lon * 1e-7), m.alt * 1e-3
        h_acc = m.h_acc * 1e-3 if getattr(m, "h_acc", 0) else 2.0
        v_acc = m.v_acc * 1e-3 if getattr(m, "v_acc", 0) else 4.0
        vel_acc = m.vel_acc * 1e-3 if getattr(m, "vel_acc", 0) else 0.3
        if self.origin is None:  # the first fix is the origin (flat earth about it: mm over a km)
            self.origin = (lat, lon, alt)
            s = math.sqrt(1 - WGS84_E2 * math.sin(lat) ** 2)
            self.metres_per_rad = (WGS84_A * (1 - WGS84_E2) / s ** 3 + alt, (WGS84_A / s + alt) * math.cos(lat))
            self.x[0:3] = 0.0
            self.P[0:3, 0:3] = np.diag([h_acc ** 2, h_acc ** 2, v_acc ** 2])
        lat0, lon0, alt0 = self.origin
        p = np.array([(lat - lat0) * self.metres_per_rad[0], (lon - lon0) * self.metres_per_rad[1], alt0 - alt])
        speed, course = m.vel * 0.01, math.radians(m.cog * 0.01)
        z = np.concatenate([p, [speed * math.cos(course), speed * math.sin(course)]])
        H = np.zeros((5, 7))
        H[0:5, 0:5] = np.eye(5)
        self.update(H, z, np.diag([h_acc ** 2, h_acc ** 2, v_acc ** 2, vel_acc ** 2, vel_acc ** 2]))
        self.last_fix_us = m.time_usec

    def baro(self, m) -> None:
        p = m.press_abs * 100.0
        if self.p0_pa is None:
            self.p0_pa = p
        height = T_B / L_B * (1.0 - (p / self.p0_pa) ** EXPONENT)  # above the first sample
        H = np.zeros((1, 7))
        H[0, 2], H[0, 6] = 1.0, 1.0  # baro down = p_down + offset
        self.update(H, np.array([-height]), np.array([[BARO_NOISE ** 2]]))


class Estimator:
    def __init__(self) -> None:
        env = os.environ.get
        self.bind = address(env("QUADSITL_ESTIMATOR_ADDR", "127.0.0.1:14561"))
        self.sim = address(env("QUADSITL_SIM_ADDR", "127.0.0.1:14560"))
        self.to = [address(a) for a in env("QUADSITL_ESTIMATE_TO", "127.0.0.1:14562").split(",") if a]
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(self.bind)
        self.sock.settimeout(0.5)
        self.mav = mavlink.MAVLink(None, srcSystem=SYSTEM, srcComponent=COMPONENT)
        self.attitude, self.position = Mahony(), PositionFilter()
        self.t_us = None
        self.ticks = 0
        self.rates = np.zeros(3)
        self.last_hello = -1e9
        self.last = (None, b"")  # (IMU time, datagram) of the last answer

    def hello(self) -> None:
        """Tell the simulator we are here (it forgets a peer silent for 10 s)."""
        now = time.monotonic()
        if now - self.last_hello >= 1.0:
            self.last_hello = now
            hb = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                                                   mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3)
            self.sock.sendto(hb.pack(self.mav), self.sim)

    def run(self) -> None:
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True  # a bad frame is skipped, not raised
        while True:
            self.hello()
            try:
                data, sender = self.sock.recvfrom(65536)
            except socket.timeout:
                continue
            if sender != self.sim:
                if sender not in self.to:
                    self.to.append(sender)  # whoever writes to us gets the estimates too
                continue
            for m in parser.parse_buffer(data) or []:
                kind = m.get_type()
                if kind == "HIGHRES_IMU":
                    self.imu(m)
                elif kind == "GPS_RAW_INT":
                    self.position.gnss(m)
                elif kind == "SCALED_PRESSURE":
                    self.position.baro(m)
                # HIL_STATE_QUATERNION is the simulator's truth, for loggers: an estimator does not read it

    def imu(self, m) -> None:
        """Every HIGHRES_IMU gets an answer, stamped with its time: the vehicle waits for it."""
        if m.time_usec == self.last[0]:  # the simulator resent a tick (our answer was lost): the same again
            self.send_datagram(self.last[1])
            return
        gyro = np.array([m.xgyro, m.ygyro, m.zgyro])
        accel = np.array([m.xacc, m.yacc, m.zacc])
        mag = np.array([m.xmag, m.ymag, m.zmag])  # gauss: only its direction is used
        usable = (m.fields_updated & IMU_ACC_GYRO_MAG == IMU_ACC_GYRO_MAG and np.all(np.isfinite(gyro))
                  and np.all(np.isfinite(accel)) and np.all(np.isfinite(mag)))
        if usable:  # (a broken sample predicts nothing: the last estimate goes out at its time)
            if self.t_us is None or not 0 < m.time_usec - self.t_us < 1_000_000:  # the first sample, a new clock
                self.attitude.align(accel, mag)
            else:
                dt = (m.time_usec - self.t_us) * 1e-6
                self.attitude.update(dt, gyro, accel, mag)
                a_ned = self.attitude.dcm() @ accel + np.array([0.0, 0.0, GRAVITY])
                self.position.predict(dt, a_ned)
            self.t_us = m.time_usec
            self.rates = gyro - self.attitude.bias
        self.send(m.time_usec)

    def send(self, t_us: int) -> None:
        """One datagram for this IMU sample: LOCAL_POSITION_NED and ATTITUDE stamped with its time
        (what the vehicle waits for), at 10 Hz ODOMETRY (with the covariance) and ESTIMATOR_STATUS,
        at 1 Hz the origin and a HEARTBEAT."""
        x, P, t_ms = self.position.x, self.position.P, t_us // 1000
        roll, pitch, yaw = self.attitude.euler()
        p, q, r = self.rates
        msgs = [mavlink.MAVLink_local_position_ned_message(t_ms, *x[0:6]),
                mavlink.MAVLink_attitude_message(t_ms, roll, pitch, yaw, p, q, r)]
        fixed = self.position.origin is not None
        if self.ticks % 10 == 0:
            nan = math.nan
            pose = [P[0, 0], P[0, 1], P[0, 2], nan, nan, nan, P[1, 1], P[1, 2], nan, nan, nan, P[2, 2],
                    nan, nan, nan, nan, nan, nan, nan, nan, nan]  # upper triangle of x y z roll pitch yaw
            vel = [P[3, 3], P[3, 4], P[3, 5], nan, nan, nan, P[4, 4], P[4, 5], nan, nan, nan, P[5, 5],
                   nan, nan, nan, nan, nan, nan, nan, nan, nan]
            msgs.append(mavlink.MAVLink_odometry_message(
                t_us, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_NED, *x[0:3], list(self.attitude.q),
                *x[3:6], p, q, r, pose, vel, 0, mavlink.MAV_ESTIMATOR_TYPE_GPS_INS, 100 if fixed else 0))
            flags = mavlink.ESTIMATOR_ATTITUDE
            recent = fixed and t_us - self.position.last_fix_us < 2_000_000
            if recent:
                flags |= (mavlink.ESTIMATOR_VELOCITY_HORIZ | mavlink.ESTIMATOR_VELOCITY_VERT
                          | mavlink.ESTIMATOR_POS_HORIZ_REL | mavlink.ESTIMATOR_POS_HORIZ_ABS
                          | mavlink.ESTIMATOR_POS_VERT_ABS)
            elif self.position.p0_pa is not None:
                flags |= mavlink.ESTIMATOR_POS_VERT_ABS | mavlink.ESTIMATOR_CONST_POS_MODE
            h_acc = math.sqrt(max(P[0, 0], P[1, 1]))
            msgs.append(mavlink.MAVLink_estimator_status_message(t_us, flags, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                                                                 h_acc, math.sqrt(P[2, 2])))
        if self.ticks % 100 == 0:
            if fixed:
                lat0, lon0, alt0 = self.position.origin
                msgs.append(mavlink.MAVLink_gps_global_origin_message(
                    round(math.degrees(lat0) * 1e7), round(math.degrees(lon0) * 1e7), round(alt0 * 1000), t_us))
            msgs.append(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                                                          mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                                          mavlink.MAV_STATE_ACTIVE, 3))
        self.ticks += 1
        data = b"".join(msg.pack(self.mav) for msg in msgs)
        self.last = (t_us, data)
        self.send_datagram(data)

    def send_datagram(self, data: bytes) -> None:
        for to in self.to:
            try:
                self.sock.sendto(data, to)
            except OSError:
                pass  # a logger that went away: the vehicle still gets its estimate


def main() -> int:
    def stop(signum, frame):
        raise SystemExit(0)

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    est = Estimator()
    print(f"estimator_process: on udp {est.bind[0]}:{est.bind[1]}, sensors from {est.sim[0]}:{est.sim[1]}, "
          f"estimates to {', '.join(f'{h}:{p}' for h, p in est.to)}", file=sys.stderr, flush=True)
    try:
        est.run()
    finally:
        est.sock.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
