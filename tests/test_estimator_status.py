"""What the estimator says on the wire about itself: ESTIMATOR_STATUS flags through a GNSS loss,
and ODOMETRY's covariance packing, decoded from real frames."""
import math

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

import estimator
from mavlink_bridge import wire
from runtime.estimator_node import DEAD_RECKONING_US, EstimatorCore, EstimatorNode
from runtime.sim_node import SimNode
from sitl.simulation import SimConfig, Simulation

M = mavlink


def through_wire(msg):
    return mavlink.MAVLink(None, 0, 0).decode(bytearray(msg.pack(mavlink.MAVLink(None, 1, 26))))


def run_on_ground(seconds, node: EstimatorNode, sim: SimNode, gnss=True):
    """The simulator's datagrams (motors off) through the estimator node, as over the wire."""
    sim.sim.gnss_enabled = gnss
    for _ in range(int(seconds * 100)):
        node.receive(sim.publish())
        sim.step()
    return node.filter.estimate()


def ground(seed: int):
    return EstimatorNode(lambda **kw: estimator.make("ins", **kw)), SimNode(Simulation(SimConfig(), seed=seed),
                                                                         policy="newest")


def test_status_flags_through_a_gnss_loss():
    filt, sim = ground(1)
    est = run_on_ground(10.0, filt, sim)
    flags = through_wire(EstimatorCore.status(est)).flags
    for f in (M.ESTIMATOR_ATTITUDE, M.ESTIMATOR_VELOCITY_HORIZ, M.ESTIMATOR_VELOCITY_VERT, M.ESTIMATOR_POS_HORIZ_REL,
              M.ESTIMATOR_POS_HORIZ_ABS, M.ESTIMATOR_POS_VERT_ABS, M.ESTIMATOR_PRED_POS_HORIZ_ABS):
        assert flags & f, f
    assert not flags & M.ESTIMATOR_CONST_POS_MODE
    # GNSS gone for 2 s: no absolute position, dead reckoning of relative position and velocity
    flags = through_wire(EstimatorCore.status(run_on_ground(2.0, filt, sim, gnss=False))).flags
    assert not flags & (M.ESTIMATOR_POS_HORIZ_ABS | M.ESTIMATOR_PRED_POS_HORIZ_ABS)
    assert flags & M.ESTIMATOR_POS_HORIZ_REL and flags & M.ESTIMATOR_VELOCITY_HORIZ and flags & M.ESTIMATOR_POS_VERT_ABS
    # past the dead-reckoning window: constant-position mode
    flags = through_wire(EstimatorCore.status(run_on_ground(DEAD_RECKONING_US / 1e6, filt, sim, gnss=False))).flags
    assert flags & M.ESTIMATOR_CONST_POS_MODE and not flags & M.ESTIMATOR_POS_HORIZ_REL
    # GNSS back
    flags = through_wire(EstimatorCore.status(run_on_ground(2.0, filt, sim))).flags
    assert flags & M.ESTIMATOR_POS_HORIZ_ABS and not flags & M.ESTIMATOR_CONST_POS_MODE


def test_odometry_covariance_round_trip():
    est = run_on_ground(5.0, *ground(2))
    msg = through_wire(wire.odometry(est.time_us, est.position_ned, est.quaternion, est.velocity_ned,
                                     est.omega_body, est.position_cov, est.attitude_cov, est.velocity_cov))
    pose = np.array(wire.covariance_from_upper_triangle(msg.pose_covariance))
    vel = np.array(wire.covariance_from_upper_triangle(msg.velocity_covariance))
    assert np.allclose(pose[:3, :3], est.position_cov, rtol=1e-6)  # float32 on the wire
    assert np.allclose(pose[3:, 3:], est.attitude_cov, rtol=1e-6)
    assert np.allclose(vel[:3, :3], est.velocity_cov, rtol=1e-6)
    assert msg.frame_id == M.MAV_FRAME_LOCAL_NED and msg.time_usec == est.time_us
    assert math.isfinite(msg.pose_covariance[0])  # NaN there would mean "unknown"
