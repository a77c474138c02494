"""A stand-in for the vehicle, for tests of the simulator and estimator processes over UDP.

It flies a scenario in lockstep on the estimator's LOCAL_POSITION_NED + ATTITUDE (same tick:
sensing at t_k, command for [t_k, t_k+1)), with the flight package's controller, and records
every frame it receives or sends in a tlog, as a ground station would.
"""
from __future__ import annotations

import socket

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from conftest import free_udp_port
from flight import Mixer, make_controller, make_scenario
from mavlink_bridge import wire
from mavlink_bridge.tlog import TlogWriter
from quadmodel.params import SEED_VEHICLE
from quadmodel.rotation import euler_to_dcm


class Stack:
    """sitl + estimator processes and this client, wired as the design card says."""

    def __init__(self, processes, tmp_path, estimator="ins", seed=1, sim_args=(), est_args=()):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        me = "127.0.0.1:%d" % self.sock.getsockname()[1]
        self.sim_port, self.est_port = free_udp_port(), free_udp_port()
        self.sim_addr = ("127.0.0.1", self.sim_port)
        self.live_record = str(tmp_path / "live.jsonl")
        self.tlog_path = str(tmp_path / "flight.tlog")
        self.sim = processes.start("-m", "sitl", "--port", str(self.sim_port), "--seed", str(seed), "--out", me,
                                   "--wait-for", "2", "--quiet", *sim_args)
        self.processes = processes
        self.est_cmd = ["-m", "estimator", "--estimator", estimator, "--port", str(self.est_port),
                        "--sim", "127.0.0.1:%d" % self.sim_port, "--out", me, *est_args]
        self.est = processes.start(*self.est_cmd, "--record", self.live_record)
        self.mav = mavlink.MAVLink(None, 1, 1)
        self.parser = mavlink.MAVLink(None, 0, 0)
        self.parser.robust_parsing = True

    def restart_estimator(self, record_path: str) -> None:
        """Kill the estimator (SIGKILL: no clean-up) and start a new one on the same port."""
        self.est.kill()
        self.est.wait(timeout=10)
        self.est = self.processes.start(*self.est_cmd, "--record", record_path)

    def fly(self, scenario="hover", seconds=20.0, controller="tracking", on_tick=None) -> dict:
        """Fly; returns per-tick truth and estimate arrays. on_tick(k) runs after tick k's command."""
        sc = make_scenario(scenario)
        ctl = make_controller(controller)
        mixer = Mixer(SEED_VEHICLE)
        tlog = TlogWriter(self.tlog_path)
        n = int(round(seconds * 100))
        sensors, estimates = {}, {}
        truth = []
        est_log = []
        self.sock.settimeout(10.0)
        k = 0
        try:
            while k < n:
                data, addr = self.sock.recvfrom(65535)
                msgs = self.parser.parse_buffer(data) or []
                tlog.write_messages(msgs)
                for m in msgs:
                    t = m.get_type()
                    if t == "HIGHRES_IMU":
                        sensors[m.time_usec] = m
                    elif t == "LOCAL_POSITION_NED":
                        estimates.setdefault(m.time_boot_ms * 1000, {})["lpn"] = m
                    elif t == "ATTITUDE":
                        estimates.setdefault(m.time_boot_ms * 1000, {})["att"] = m
                    elif t == "HIL_STATE_QUATERNION":
                        truth.append((m.time_usec, m.lat, m.lon, m.alt))
                t_k = k * 10_000
                e = estimates.get(t_k)
                if t_k in sensors and e and "lpn" in e and "att" in e:
                    lpn, att = e["lpn"], e["att"]
                    x = state_from_estimate(lpn, att)
                    est_log.append((t_k, lpn.x, lpn.y, lpn.z))
                    alloc = mixer.allocate(*ctl.control(x, sc.trajectory.sample(k * 0.01)))
                    cmd = wire.hil_actuator_controls(t_k, list(alloc.commands))
                    frame = cmd.pack(self.mav)
                    self.sock.sendto(frame, self.sim_addr)
                    tlog.write_frames([frame])
                    del sensors[t_k], estimates[t_k]
                    if on_tick is not None:
                        on_tick(k)
                    k += 1
        finally:
            tlog.close()
        return {"truth": truth, "estimate": np.array(est_log)}

    def stop(self):
        for proc in (self.sim, self.est):
            if proc.poll() is None:
                proc.terminate()
        outs = [proc.communicate(timeout=10) for proc in (self.sim, self.est)]
        self.sock.close()
        return outs


def state_from_estimate(lpn, att) -> list:
    """12-state [phi theta psi p q r u v w X Y Z] from LOCAL_POSITION_NED and ATTITUDE."""
    v_body = euler_to_dcm(att.roll, att.pitch, att.yaw).T @ np.array([lpn.vx, lpn.vy, lpn.vz])
    return [att.roll, att.pitch, att.yaw, att.rollspeed, att.pitchspeed, att.yawspeed,
            float(v_body[0]), float(v_body[1]), float(v_body[2]), lpn.x, lpn.y, lpn.z]
