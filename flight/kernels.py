"""The vehicle's per-tick control arithmetic, compiled (numba): the tracking controller's cascade
and the mixer's allocation.

Plain functions over float64 arrays, `@njit(cache=True)` without fastmath, each the Python it
replaced operation for operation (`flight.tracking`, `flight.mixer` keep the readable faces and
the reasons); NUMBA_DISABLE_JIT=1 runs them as that Python. `py_min`/`py_max` are Python's
min/max of two numbers exactly (the first argument unless the second is strictly smaller /
larger), so that NaN goes where it went before.

Layouts (the classes fill them once):
    tracking gains g (27,): see `TRACKING_GAINS` in flight/tracking.py
    tracking state (6,): position-error integrals x, y, z (m s); rate integrators p, q, r (rad/s^2)
    reference (10,): p_ned, v_ned, a_ned, yaw
    mixer m (47,): see `Mixer._params` in flight/mixer.py
"""
from __future__ import annotations

import math

from quadmodel.jit import njit

# tracking gains, by index
(DT, INT_LIMIT, KI_XY, KI_Z, KP_XY, KD_XY, KP_Z, KD_Z, MASS, GRAVITY, DRAG, F_MIN, TAN_TILT, K_ATT_RP,
 K_ATT_YAW, RATE_MAX_RP, RATE_MAX_YAW, IXX, IYY, IZZ, K_RATE_RP, K_RATE_YAW, F_TRIM, KI_RATE_RP, KI_RATE_YAW,
 RATE_INT_LIMIT_RP, RATE_INT_LIMIT_YAW) = range(27)
N_TRACKING_GAINS = 27


@njit
def py_min(a, b):
    return b if b < a else a


@njit
def py_max(a, b):
    return b if b > a else a


@njit
def rotation(phi, th, psi):
    """R = body -> NED for Z-Y-X Euler angles, row by row: (r11, r12, r13, r21, ..., r33)."""
    sph, cph = math.sin(phi), math.cos(phi)
    sth, cth = math.sin(th), math.cos(th)
    sps, cps = math.sin(psi), math.cos(psi)
    return (cth * cps, sph * sth * cps - cph * sps, cph * sth * cps + sph * sps,
            cth * sps, sph * sth * sps + cph * cps, cph * sth * sps - sph * cps,
            -sth, sph * cth, cph * cth)


@njit
def attitude(x, phi_ref, th_ref, psi_ref, f_t, yaw_rate_ff, g, state, out):
    """Stage 4 of the cascade: (f_t, tau_x, tau_y, tau_z) into out[0:4]; the rate integrators in
    state[3:6] learn while f_t is above the trim threshold."""
    phi, th, psi, p, q, r = x[0], x[1], x[2], x[3], x[4], x[5]
    sph, cph = math.sin(phi), math.cos(phi)
    sth, cth = math.sin(th), math.cos(th)
    kr, ky = g[K_ATT_RP], g[K_ATT_YAW]
    phi_dot = kr * (phi_ref - phi)
    th_dot = kr * (th_ref - th)
    psi_dot = ky * ((psi_ref - psi + math.pi) % (2.0 * math.pi) - math.pi) + yaw_rate_ff
    rmax, ymax = g[RATE_MAX_RP], g[RATE_MAX_YAW]
    p_cmd = py_min(py_max(phi_dot - sth * psi_dot, -rmax), rmax)
    q_cmd = py_min(py_max(cph * th_dot + sph * cth * psi_dot, -rmax), rmax)
    r_cmd = py_min(py_max(-sph * th_dot + cph * cth * psi_dot, -ymax), ymax)
    ep, eq, er = p_cmd - p, q_cmd - q, r_cmd - r
    ip, iq, ir = state[3], state[4], state[5]  # the integrals of the errors of past ticks
    ixx, iyy, izz = g[IXX], g[IYY], g[IZZ]
    krp, kry = g[K_RATE_RP], g[K_RATE_YAW]
    out[0] = f_t
    out[1] = ixx * (krp * ep + ip) - (iyy - izz) * q * r
    out[2] = iyy * (krp * eq + iq) - (izz - ixx) * p * r
    out[3] = izz * (kry * er + ir) - (ixx - iyy) * p * q
    if f_t > g[F_TRIM]:  # airborne thrust: learn the trim (held on the ground and at idle)
        kip, kiy, lrp, ly = g[KI_RATE_RP], g[KI_RATE_YAW], g[RATE_INT_LIMIT_RP], g[RATE_INT_LIMIT_YAW]
        ip, iq, ir = ip + kip * ep, iq + kip * eq, ir + kiy * er
        state[3] = lrp if ip > lrp else -lrp if ip < -lrp else ip
        state[4] = lrp if iq > lrp else -lrp if iq < -lrp else iq
        state[5] = ly if ir > ly else -ly if ir < -ly else ir


@njit
def tracking(x, ref, g, state, out):
    """The cascade for state estimate x (12,) and reference ref (10,): out[0:4] the control
    input, out[4:7] the commanded NED acceleration, out[7:10] the attitude reference."""
    u, v, w, X, Y, Z = x[6], x[7], x[8], x[9], x[10], x[11]
    r11, r12, r13, r21, r22, r23, r31, r32, r33 = rotation(x[0], x[1], x[2])
    vn = r11 * u + r12 * v + r13 * w
    ve = r21 * u + r22 * v + r23 * w
    vd = r31 * u + r32 * v + r33 * w

    # 1. Position loop with acceleration feed-forward.
    pxr, pyr, pzr, vxr, vyr, vzr, axr, ayr, azr = ref[0], ref[1], ref[2], ref[3], ref[4], ref[5], ref[6], ref[7], ref[8]
    ex, ey, ez = pxr - X, pyr - Y, pzr - Z
    dt, lim = g[DT], g[INT_LIMIT]
    if g[KI_XY] > 0.0:
        bound = lim / g[KI_XY]
        state[0] = py_min(py_max(state[0] + ex * dt, -bound), bound)
        state[1] = py_min(py_max(state[1] + ey * dt, -bound), bound)
    if g[KI_Z] > 0.0:
        bound = lim / g[KI_Z]
        state[2] = py_min(py_max(state[2] + ez * dt, -bound), bound)
    ax = axr + g[KP_XY] * ex + g[KD_XY] * (vxr - vn) + g[KI_XY] * state[0]
    ay = ayr + g[KP_XY] * ey + g[KD_XY] * (vyr - ve) + g[KI_XY] * state[1]
    az = azr + g[KP_Z] * ez + g[KD_Z] * (vzr - vd) + g[KI_Z] * state[2]
    out[4], out[5], out[6] = ax, ay, az

    # 2. Force the rotors must produce (NED), drag feed-forward at the reference velocity.
    m = g[MASS]
    cv = g[DRAG] * math.sqrt(vxr * vxr + vyr * vyr + vzr * vzr)
    fx = m * ax + cv * vxr
    fy = m * ay + cv * vyr
    fz = py_min(m * (az - g[GRAVITY]) + cv * vzr, -g[F_MIN])
    fh = math.hypot(fx, fy)
    fh_max = -fz * g[TAN_TILT]
    if fh > fh_max:
        fx, fy = fx * fh_max / fh, fy * fh_max / fh

    # 3. Tilt reference from the force direction at the reference yaw; thrust by projection.
    psi_ref = ref[9]
    cr, sr = math.cos(psi_ref), math.sin(psi_ref)
    fx_h = cr * fx + sr * fy  # force in the reference heading frame
    fy_h = -sr * fx + cr * fy
    fnorm = math.sqrt(fx * fx + fy * fy + fz * fz)
    phi_ref = math.asin(fy_h / fnorm)
    th_ref = math.atan2(-fx_h, -fz)
    out[7], out[8], out[9] = phi_ref, th_ref, psi_ref
    f_t = py_max(-(fx * r13 + fy * r23 + fz * r33), 0.0)

    # 4. Attitude: Euler-rate commands -> body-rate commands -> torques.
    attitude(x, phi_ref, th_ref, psi_ref, f_t, 0.0, g, state, out)


# mixer parameters, by index
W_MAX, COLLECTIVE, YAW_HEADROOM_SQ, YAW_ABS_MAX, INV_OMEGA_MAX = range(5)
ROLL, PITCH, YAW, MIX = 5, 9, 13, 17  # 4 each, then the 4x4 mixer row-major (16)
N_MIXER_PARAMS = 33


@njit
def _yaw_headroom(cc_request, r, y, tau_z, s, m, pairs_up, pairs_down):
    """Rule 3's exception (flight.mixer): (yaw scale, collective)."""
    w_max = m[W_MAX]
    inv_tau_z = 1.0 / tau_z
    pairs = pairs_up if tau_z > 0.0 else pairs_down
    for k in range(pairs.shape[0]):
        i, j, inv_dyz = int(pairs[k, 0]), int(pairs[k, 1]), pairs[k, 2]
        s_ij = (w_max - r[i] + r[j]) * inv_dyz * inv_tau_z
        if s_ij < s:
            s = s_ij
    if s < 0.0:
        s = 0.0
    v0, v1, v2, v3 = r[0] + s * y[0], r[1] + s * y[1], r[2] + s * y[2], r[3] + s * y[3]
    v_min = py_min(py_min(py_min(v0, v1), v2), v3)
    v_max = py_max(py_max(py_max(v0, v1), v2), v3)
    return s, py_min(py_max(cc_request, -v_min), w_max - v_max)


@njit
def allocate(f_t, tau_x, tau_y, tau_z, m, pairs_up, pairs_down, out):
    """Motor commands for a finite request: out[0:4] commands, out[4:8] rotor speeds squared,
    out[8:12] the achieved wrench, out[12] 1.0 when saturated."""
    w_max = m[W_MAX]
    cc = cc_request = m[COLLECTIVE] * f_t
    r = [m[ROLL + i] * tau_x + m[PITCH + i] * tau_y for i in range(4)]
    y = [m[YAW + i] * tau_z for i in range(4)]
    w = [cc + r[i] + y[i] for i in range(4)]
    w_min_v = py_min(py_min(py_min(w[0], w[1]), w[2]), w[3])
    w_max_v = py_max(py_max(py_max(w[0], w[1]), w[2]), w[3])
    saturated = w_min_v < 0.0 or w_max_v > w_max
    if saturated:
        r_lo = py_min(py_min(py_min(r[0], r[1]), r[2]), r[3])
        r_hi = py_max(py_max(py_max(r[0], r[1]), r[2]), r[3])
        if r_hi - r_lo > w_max:
            scale = w_max / (r_hi - r_lo)
            for i in range(4):
                r[i] = r[i] * scale
            r_lo, r_hi = r_lo * scale, r_hi * scale
        cc = py_min(py_max(cc, -r_lo), w_max - r_hi)
        s = 1.0
        for i in range(4):
            base = cc + r[i]
            if y[i] > 0.0:
                s = py_min(s, (w_max - base) / y[i])
            elif y[i] < 0.0:
                s = py_min(s, base / -y[i])
        s = py_max(s, 0.0)
        if s < 1.0:
            a = m[YAW_ABS_MAX] * abs(tau_z)  # the request's yaw differential on its largest rotor
            share = 1.0 if a <= m[YAW_HEADROOM_SQ] else m[YAW_HEADROOM_SQ] / a
            if s < share:
                s, cc = _yaw_headroom(cc_request, r, y, tau_z, share, m, pairs_up, pairs_down)
        for i in range(4):
            w[i] = py_min(py_max(cc + r[i] + s * y[i], 0.0), w_max)
    k = m[INV_OMEGA_MAX]
    for i in range(4):
        out[i] = math.sqrt(w[i]) * k
        out[4 + i] = w[i]
    for j in range(4):
        b = MIX + 4 * j
        out[8 + j] = m[b] * w[0] + m[b + 1] * w[1] + m[b + 2] * w[2] + m[b + 3] * w[3]
    out[12] = 1.0 if saturated else 0.0


# LQR tracking parameters p, by index (flight.lqr_tracking.LqrTrackingController fills them)
(L_MASS, L_GRAVITY, L_IXX, L_IYY, L_IZZ, L_DRAG, L_DT, L_LAG, L_F_HOVER, L_YAW_RATE_MAX, L_LIMIT, L_TRACK,
 L_NI, L_NW, L_DELAY, L_DIST_GAIN, L_DIST_MAX) = (0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 14, 15, 16, 17, 18, 19)
N_LQR_PARAMS = 20
# its state s: integrals (4), the motors' wrench (4), the command acting (4), then the reference
# yaw of the last tick, whether there was one, landed, whether the mixer cut the last command, the
# disturbance force estimate (NED, N) and the command that acted over the last tick (4)
(S_XI, S_WRENCH, S_ACTING, S_YAW_PREV, S_HAVE_YAW, S_LANDED, S_CUT, S_DIST, S_ACTING_PREV) = (
    0, 4, 8, 12, 13, 14, 15, 16, 19)
N_LQR_STATE = 23
INTEGRATED = (9, 10, 11, 2)  # X, Y, Z, psi: the states whose errors are integrated


@njit
def flat(ax, ay, az, vx, vy, vz, yaw, yaw_rate, jx, jy, jz, dx, dy, dz, p, out):
    """The state and input a reference needs, by differential flatness (flight.lqr_tracking's
    docstring, and its `flat_state`, which calls this), with an external force (dx, dy, dz) (NED,
    N) besides gravity and the drag: out[0:9] the attitude, rates and body velocity, out[9:13]
    the input."""
    m, c_d = p[L_MASS], p[L_DRAG]
    speed = math.sqrt(vx * vx + vy * vy + vz * vz)
    fx = m * ax + c_d * speed * vx - dx
    fy = m * ay + c_d * speed * vy - dy
    fz = m * (az - p[L_GRAVITY]) + c_d * speed * vz - dz
    f_t = math.sqrt(fx * fx + fy * fy + fz * fz)
    c, s = math.cos(yaw), math.sin(yaw)
    fx_h, fy_h = c * fx + s * fy, -s * fx + c * fy
    phi = math.asin(py_max(-1.0, py_min(1.0, fy_h / f_t)))
    th = math.atan2(-fx_h, -fz)
    sph, cph, cth = math.sin(phi), math.cos(phi), math.cos(th)
    r11, r12, r13, r21, r22, r23, r31, r32, r33 = rotation(phi, th, yaw)
    ub = r11 * vx + r21 * vy + r31 * vz
    vb = r12 * vx + r22 * vy + r32 * vz
    wb = r13 * vx + r23 * vy + r33 * vz
    va = vx * ax + vy * ay + vz * az
    k = c_d * (va / speed) if speed > 1e-9 else 0.0
    dfx = m * jx + c_d * speed * ax + k * vx
    dfy = m * jy + c_d * speed * ay + k * vy
    dfz = m * jz + c_d * speed * az + k * vz
    zx, zy, zz = -fx / f_t, -fy / f_t, -fz / f_t
    proj = zx * dfx + zy * dfy + zz * dfz
    zdx, zdy, zdz = -(dfx - zx * proj) / f_t, -(dfy - zy * proj) / f_t, -(dfz - zz * proj) / f_t
    qb0 = r11 * zdx + r21 * zdy + r31 * zdz
    qb1 = r12 * zdx + r22 * zdy + r32 * zdz
    pr, qr = -qb1, qb0
    rr = (yaw_rate * cth - qr * sph) / cph
    ixx, iyy, izz = p[L_IXX], p[L_IYY], p[L_IZZ]
    out[0], out[1], out[2], out[3], out[4], out[5], out[6], out[7], out[8] = phi, th, yaw, pr, qr, rr, ub, vb, wb
    out[9] = f_t
    out[10] = -(iyy - izz) * qr * rr
    out[11] = -(izz - ixx) * pr * rr
    out[12] = -(ixx - iyy) * pr * qr


@njit
def disturbance(x, sf, p, s):
    """Update the estimate of the external force on the vehicle (NED, N; s[S_DIST:S_DIST+3])
    from the accelerometer's specific force sf (body FRD, m/s^2): what the accelerometer
    measures beyond the rotors' thrust (the motors' model, s[S_WRENCH]) and the drag the model
    expects at the estimated velocity, low-passed with gain p[L_DIST_GAIN] per tick. Held
    (neither updated nor zeroed) on the ground, where the ground's push is no gust and zeroing
    would step the thrust; held when a sample is missing (NaN) or when it reads more than
    p[L_DIST_MAX] in any axis (a touchdown's impulse, a bump: no wind pushes that hard). Zero
    when turned off (gain 0); `LqrTrackingController.reset` zeroes it before a flight."""
    if p[L_DIST_GAIN] <= 0.0:
        s[S_DIST], s[S_DIST + 1], s[S_DIST + 2] = 0.0, 0.0, 0.0
        return
    if s[S_LANDED] != 0.0 or not (math.isfinite(sf[0]) and math.isfinite(sf[1]) and math.isfinite(sf[2])):
        return
    m, c_d = p[L_MASS], p[L_DRAG]
    ex, ey, ez = m * sf[0], m * sf[1], m * sf[2] + s[S_WRENCH]  # the thrust acts along body -z
    r11, r12, r13, r21, r22, r23, r31, r32, r33 = rotation(x[0], x[1], x[2])
    vx = r11 * x[6] + r12 * x[7] + r13 * x[8]
    vy = r21 * x[6] + r22 * x[7] + r23 * x[8]
    vz = r31 * x[6] + r32 * x[7] + r33 * x[8]
    speed = math.sqrt(vx * vx + vy * vy + vz * vz)
    g, lim = p[L_DIST_GAIN], p[L_DIST_MAX]
    dx = r11 * ex + r12 * ey + r13 * ez + c_d * speed * vx
    dy = r21 * ex + r22 * ey + r23 * ez + c_d * speed * vy
    dz = r31 * ex + r32 * ey + r33 * ez + c_d * speed * vz
    if abs(dx) > lim or abs(dy) > lim or abs(dz) > lim:
        return
    s[S_DIST] += g * (dx - s[S_DIST])
    s[S_DIST + 1] += g * (dy - s[S_DIST + 1])
    s[S_DIST + 2] += g * (dz - s[S_DIST + 2])


@njit
def lqr_tracking(x, ref, sf, K, p, s, z, f, out):
    """One step of flight.lqr_tracking.LqrTrackingController for state estimate x (12,),
    reference ref (10,: p_ned, v_ned, a_ned, yaw), the accelerometer's specific force sf (3,,
    body, m/s^2; NaN if none) and the yaw's gain K (4, nz): out[0:4] the command, out[4:16]
    x_ref, out[16:20] u_ff; s updated; z (nz,) and f (13,) work vectors."""
    pi2 = 2.0 * math.pi
    yaw_ref = ref[9]
    if p[L_TRACK] != 0.0:
        rate = 0.0
        if s[S_HAVE_YAW] != 0.0:
            d = (yaw_ref - s[S_YAW_PREV] + math.pi) % pi2 - math.pi
            lim = p[L_YAW_RATE_MAX]
            rate = py_max(-lim, py_min(lim, d / p[L_DT]))
        disturbance(x, sf, p, s)
        flat(ref[6], ref[7], ref[8], ref[3], ref[4], ref[5], yaw_ref, rate, 0.0, 0.0, 0.0,
             s[S_DIST], s[S_DIST + 1], s[S_DIST + 2], p, f)
        for i in range(9):
            out[4 + i] = f[i]
        for i in range(4):
            out[16 + i] = f[9 + i]
    else:  # the seed's stationary points
        for i in range(9):
            out[4 + i] = 0.0
        out[6] = yaw_ref
        out[16], out[17], out[18], out[19] = p[L_F_HOVER], 0.0, 0.0, 0.0
    s[S_YAW_PREV], s[S_HAVE_YAW] = yaw_ref, 1.0
    out[13], out[14], out[15] = ref[0], ref[1], ref[2]
    for i in range(12):
        z[i] = x[i] - out[4 + i]
    z[2] = (x[2] - yaw_ref + math.pi) % pi2 - math.pi
    ni, nw = int(p[L_NI]), int(p[L_NW])
    w0 = 12 + ni
    c0 = w0 + nw
    nz = z.shape[0]
    if s[S_LANDED] != 0.0:
        for i in range(8):
            z[i] = 0.0
        z[9] = 0.0
        z[10] = 0.0
        for i in range(12, nz):
            z[i] = 0.0
    else:
        if ni > 0 and s[S_ACTING] > 0.5 * p[L_F_HOVER] and s[S_CUT] == 0.0:
            ok = True  # conditional integration: no step beyond an input's limit
            for j in range(4):
                added = 0.0
                for i in range(4):
                    added += K[j, 12 + i] * (s[S_XI + i] + z[INTEGRATED[i]] * p[L_DT])
                if abs(added) > p[L_LIMIT + j]:
                    ok = False
            if ok:
                for i in range(4):
                    s[S_XI + i] += z[INTEGRATED[i]] * p[L_DT]
        for i in range(ni):
            z[12 + i] = s[S_XI + i]
        for i in range(nw):
            z[w0 + i] = s[S_WRENCH + i] - out[16 + i]
        if p[L_DELAY] != 0.0:
            for i in range(4):
                z[c0 + i] = s[S_ACTING + i] - out[16 + i]
            if nz > c0 + 4:  # a lossy link's law (`lossy_link_gain`): the command that acted last
                for i in range(4):
                    z[c0 + 4 + i] = s[S_ACTING_PREV + i] - out[16 + i]
    for j in range(4):
        acc = 0.0
        for i in range(nz):
            acc += K[j, i] * z[i]
        out[j] = out[16 + j] - acc
    if s[S_LANDED] != 0.0:  # relaxed: the torques are the feed-forward's
        for j in range(1, 4):
            out[j] = out[16 + j]
    a = p[L_LAG]
    for j in range(4):  # the motors' wrench one tick on, under the command acting over it
        acting = s[S_ACTING + j] if p[L_DELAY] != 0.0 else out[j]
        s[S_WRENCH + j] = a * s[S_WRENCH + j] + (1.0 - a) * acting
        s[S_ACTING_PREV + j] = acting
        s[S_ACTING + j] = out[j]


@njit
def lqr_mixed(x, ref, sf, K, p, s, z, f, out, m, pairs_up, pairs_down, alloc):
    """`lqr_tracking`, then, for a finite command, `allocate` of it into alloc and the wrench the
    mixer gives taken as what will act (`LqrTrackingController.applied`): the three calls of a
    tick of the vehicle's position controller (`autopilot.pilot`) in one. True when it
    allocated; False for a command that is not finite (out[0:4]; nothing allocated or applied,
    which the caller's mixer refuses with its error)."""
    lqr_tracking(x, ref, sf, K, p, s, z, f, out)
    if not (math.isfinite(out[0]) and math.isfinite(out[1]) and math.isfinite(out[2]) and math.isfinite(out[3])):
        return False
    allocate(out[0], out[1], out[2], out[3], m, pairs_up, pairs_down, alloc)
    for j in range(4):
        s[S_ACTING + j] = alloc[8 + j]
    s[S_CUT] = alloc[12]  # 1.0 when the mixer cut the command, as `applied` sets it
    return True



# a rest-ended cubic Hermite segment (`autopilot.navigator.Navigator.segment`), by index:
# start time (s), duration (s), start position p0 (NED m), end position p1, start velocity
# times the duration v0 T (m), yaw (rad)
SEG_T0, SEG_T, SEG_P0, SEG_P1, SEG_V0T, SEG_YAW = 0, 1, 2, 5, 8, 11
N_SEGMENT = 12
# an estimate as `state_from_ned` takes it: p_ned (m), v_ned (m/s), euler (rad), omega_body (rad/s)
N_ESTIMATE = 12
YAW_GAINS = 360  # the LQR's gain schedule: one gain per degree of yaw (`flight.lqr.gain_index`)


@njit
def hermite_reference(seg, t_s, ref):
    """The reference (10,: p_ned, v_ned, a_ned, yaw) at t_s of the cubic from (p0, v0) to (p1, 0)
    over [t0, t0 + T] in seg (`SEG_*`), p1 at rest after it: `Navigator._cubic`, operation for
    operation."""
    T = seg[SEG_T]
    s = (t_s - seg[SEG_T0]) / T
    yaw = seg[SEG_YAW]
    if s >= 1.0:
        for i in range(3):
            ref[i], ref[3 + i], ref[6 + i] = seg[SEG_P1 + i], 0.0, 0.0
        ref[9] = yaw
        return
    if s < 0.0:
        s = 0.0
    s2 = s * s
    s3 = s2 * s
    h00, h10, h01 = 2.0 * s3 - 3.0 * s2 + 1.0, s3 - 2.0 * s2 + s, -2.0 * s3 + 3.0 * s2
    d00, d10, d01 = (6.0 * s2 - 6.0 * s) / T, (3.0 * s2 - 4.0 * s + 1.0) / T, (6.0 * s - 6.0 * s2) / T
    T2 = T * T
    a00, a10, a01 = (12.0 * s - 6.0) / T2, (6.0 * s - 4.0) / T2, (6.0 - 12.0 * s) / T2
    for i in range(3):
        p0, p1, v = seg[SEG_P0 + i], seg[SEG_P1 + i], seg[SEG_V0T + i]
        ref[i] = h00 * p0 + h10 * v + h01 * p1
        ref[3 + i] = d00 * p0 + d10 * v + d01 * p1
        ref[6 + i] = a00 * p0 + a10 * v + a01 * p1
    ref[9] = yaw


@njit
def state_from_ned(e, x):
    """The controllers' state x (12,: phi theta psi p q r u v w X Y Z; rad, rad/s, m/s body FRD,
    m NED) of an estimate e (`N_ESTIMATE`,): `autopilot.belief.state_vector` of a current
    estimate, operation for operation."""
    phi, th, psi = e[6], e[7], e[8]
    vn, ve, vd = e[3], e[4], e[5]
    sph, cph, sth, cth, sps, cps = (math.sin(phi), math.cos(phi), math.sin(th), math.cos(th), math.sin(psi),
                                    math.cos(psi))
    x[0], x[1], x[2] = phi, th, psi
    x[3], x[4], x[5] = e[9], e[10], e[11]
    # v_body = R^T v_ned, R = body -> NED (Z-Y-X)
    x[6] = cth * cps * vn + cth * sps * ve - sth * vd
    x[7] = (sph * sth * cps - cph * sps) * vn + (sph * sth * sps + cph * cps) * ve + sph * cth * vd
    x[8] = (cph * sth * cps + sph * sps) * vn + (cph * sth * sps - sph * cps) * ve + cph * cth * vd
    x[9], x[10], x[11] = e[0], e[1], e[2]


# what `lqr_segment_mixed` did
SEGMENT_DECLINED, SEGMENT_MIXED, SEGMENT_NOT_FINITE = 0, 1, 2
YAW_GAIN_RANGE_RAD = 1e6  # a yaw beyond this is left to the Python path (whose gain index is exact)


@njit
def lqr_segment_mixed(t_s, seg, e, sf, gains, p, s, z, f, x, ref, out, m, pairs_up, pairs_down, alloc):
    """A tick of the vehicle's position controller on a navigator's segment, in one call: the
    reference at t_s (`hermite_reference`, into ref), the state of the estimate e
    (`state_from_ned`, into x), the yaw's gain of the schedule gains (YAW_GAINS, 4, nz;
    `flight.lqr.gain_index`), then `lqr_mixed`. SEGMENT_MIXED when it allocated,
    SEGMENT_NOT_FINITE for a command that is not finite (as `lqr_mixed`'s False), and
    SEGMENT_DECLINED, with nothing changed, for a yaw beyond YAW_GAIN_RANGE_RAD or not finite."""
    psi = e[8]
    if not -YAW_GAIN_RANGE_RAD < psi < YAW_GAIN_RANGE_RAD:
        return SEGMENT_DECLINED
    hermite_reference(seg, t_s, ref)
    state_from_ned(e, x)
    k = int(math.floor(math.degrees(psi) + 0.5)) % YAW_GAINS
    if lqr_mixed(x, ref, sf, gains[k], p, s, z, f, out, m, pairs_up, pairs_down, alloc):
        return SEGMENT_MIXED
    return SEGMENT_NOT_FINITE
