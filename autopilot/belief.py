"""What the vehicle believes about itself, from the estimate and, when the estimate is late, the
vehicle's own fallback attitude (`autopilot.fallback`). Plain functions of their inputs."""
from __future__ import annotations

import math

from .interface import Estimate

STALE_ATTITUDE_US = 25_000  # an estimate older than this flies on the fallback's attitude


def state_vector(est: Estimate | None, fallback, t_us: int):
    """[phi theta psi p q r u v w X Y Z] (rad, rad/s, m/s body FRD, m NED) at t_us, None without
    an estimate.

    An estimate older than this tick (lost or late on the way, in real time): the rates are this
    tick's gyro less the bias, as ArduPilot's rate loop flies on the gyro, not on a delayed
    estimate. Older than STALE_ATTITUDE_US its attitude is stale too, and 0.5 s of a stale
    attitude (the EKF failsafe's delay) is enough to flip the vehicle: then the fallback's
    attitude, with position and velocity from the last estimate meanwhile."""
    if est is None:
        return None
    phi, th, psi = est.euler
    p, q, r = est.omega_body
    fb = fallback
    if not current(est, fb, t_us):
        p, q, r = fb.omega_body_rad_s
        if t_us - est.time_us > STALE_ATTITUDE_US:
            phi, th, psi = fb.euler_rad
    vn, ve, vd = est.v_ned
    sph, cph, sth, cth, sps, cps = (math.sin(phi), math.cos(phi), math.sin(th), math.cos(th), math.sin(psi),
                                    math.cos(psi))
    # v_body = R^T v_ned, R = body -> NED (Z-Y-X)
    u = cth * cps * vn + cth * sps * ve - sth * vd
    v = (sph * sth * cps - cph * sps) * vn + (sph * sth * sps + cph * cps) * ve + sph * cth * vd
    w = (cph * sth * cps + sph * sps) * vn + (cph * sth * sps - sph * cps) * ve + cph * cth * vd
    x, y, z = est.p_ned
    return [phi, th, psi, p, q, r, u, v, w, x, y, z]


def current(est: Estimate, fallback, t_us: int) -> bool:
    """The estimate est is all `state_vector` reads at t_us: it is this tick's (or newer), or there
    is no fallback with a sample to take the rates from."""
    return t_us - est.time_us <= 0 or fallback is None or fallback.time_us is None


def nav_state(est: Estimate | None, fallback, t_us: int) -> Estimate | None:
    """What the vehicle believes at t_us, for telemetry and height rules: the estimate while it is
    fresh; on the fallback, its attitude, rates, height and climb rate with the last estimated
    horizontal position (horizontal velocity unknown: reported as 0)."""
    if est is None:
        return None
    fb = fallback
    if (fb is None or fb.time_us is None or t_us - est.time_us <= STALE_ATTITUDE_US
            or not math.isfinite(fb.z_ned + fb.vz_ned)):  # a fallback without a barometer sample yet
        return est
    return Estimate(fb.time_us, (est.p_ned[0], est.p_ned[1], fb.z_ned), (0.0, 0.0, fb.vz_ned), fb.euler_rad,
                    fb.omega_body_rad_s)
