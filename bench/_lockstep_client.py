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
while True:
    # The first frame of each datagram is HIGHRES_IMU; read its time_usec straight from the
    # payload (MAVLink 2 header is 10 bytes, time_usec is the first field) to keep the client cheap.
    if data[0] == 0xFD and data[7] | data[8] << 8 | data[9] << 16 == IMU_ID:
        t_us = struct.unpack_from("<Q", data, 10)[0]
        if mode == "lockstep":
            sock.sendto(command(t_us), sim)
    try:
        data = sock.recv(65535)
    except socket.timeout:
        break
