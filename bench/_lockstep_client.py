"""Minimal peer for bench_sim.py: answers each HIGHRES_IMU with a hover command (lockstep) or just listens."""
import socket
import struct
import sys

from pymavlink.dialects.v20 import ardupilotmega as mavlink

port, mode = int(sys.argv[1]), sys.argv[2]
sim = ("127.0.0.1", port)
sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
sock.bind(("127.0.0.1", 0))
mav = mavlink.MAVLink(None, 1, 1)
hover = 0.7071
ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED


def command(t_us):
    return mavlink.MAVLink_hil_actuator_controls_message(t_us, [hover] * 4 + [0.0] * 12, ARMED, 0).pack(mav)


sock.settimeout(0.2)
while True:  # knock until the simulator answers
    sock.sendto(command(0), sim)
    try:
        data = sock.recv(65535)
        break
    except socket.timeout:
        continue
sock.settimeout(2.0)
IMU_ID = mavlink.MAVLINK_MSG_ID_HIGHRES_IMU


def imu_time(data: bytes):
    """time_usec of the HIGHRES_IMU frame in a datagram, read straight from the bytes (cheap):
    walk MAVLink 2 frames (10-byte header, payload, 2-byte CRC); time_usec is the first field."""
    i = 0
    while i + 12 <= len(data) and data[i] == 0xFD:
        if data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16 == IMU_ID:
            return struct.unpack_from("<Q", data, i + 10)[0]
        i += 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
    return None


while True:
    t_us = imu_time(data)
    if t_us is not None and mode == "lockstep":
        sock.sendto(command(t_us), sim)
    try:
        data = sock.recv(65535)
    except socket.timeout:
        break
