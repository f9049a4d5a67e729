"""The flatness map (paper IV-B): desired acceleration and heading -> collective thrust and
attitude, at any attitude up to inverted.

The paper works in NED with thrust along -z_body (eq. 15-16: ``a = u_p + g e_z``, ``u_p`` the
specific thrust). Converted to this project's z-up world and body frames (thrust along
+z_body, gravity ``-g e_z``):

* the specific thrust vector the rotors must supply is ``f = a_des + g e_z`` (m/s^2);
* eq. 22, thrust projected on the *current* body z axis and clipped: ``T = clip(f . z_b,
  T_min, T_max)`` (mass-normalised, m/s^2);
* eq. 23-25, roll and pitch from the thrust direction: with ``R = Rz(psi) Ry(theta) Rx(phi)``
  and ``z' = Rz(psi)^T f / |f| = (cos(phi) sin(theta), -sin(phi), cos(phi) cos(theta))``:
  ``phi = asin(-z'_2)``, ``theta = atan2(z'_1, z'_3)`` (:func:`desired_roll_pitch`). This is
  singular at 90 deg roll, and the yaw is ill-defined where the thrust axis passes the
  heading, so the inner loop does not use it; it uses:
* the full attitude, tilt first (:func:`desired_attitude`, quaternion wxyz, body -> world):
  the smallest rotation that takes the body z axis of a reference attitude (the current one)
  to ``z = f / |f|``, then a rotation about the new z axis that turns the body x axis toward
  the heading's target (:func:`heading_target`): the body x with ZYX Euler yaw psi while the
  thrust points up or down, blending into the unit vector perpendicular to z nearest to
  ``x_C = (cos psi, sin psi, 0)`` as the thrust turns horizontal (where ZYX yaw is
  undefined). The target vanishes only where the thrust axis is ``+-x_C``; within
  ``HEADING_FADE`` of that (its length) the heading rotation fades out linearly. No chart
  switch, no singularity: the attitude is continuous in ``f`` through horizontal and
  downward thrust (from a continuous reference attitude), and the yaw never jumps when the
  thrust axis passes the heading. Tilt comes first: the heading rotation never moves z.
  (Topology leaves one thing to choose: pitching over the top of a loop straight through
  ``x_C`` leaves the nose pointing back, half a turn from the heading, which is the nose's
  horizontal direction; past the fade band the rotation asks for that half turn, always the
  same way round, and the attitude loop flies it at the vehicle's yaw-rate limit. A heading
  reference that faces the velocity, as the planner's ``forward`` yaw, asks for none.)
* the body-rate feed-forward (:func:`body_rate_feedforward`): the rate of the thrust
  direction ``z x f' / |f|`` (``f'`` the rate of ``f``, from the reference jerk) plus the
  heading rate about z, ``psi' z_z`` (faded as above), in the body frame.

The functions are numba-compiled (they run inside the 1 kHz inner loop) and have plain-numpy
semantics; arrays are float64.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from trackdesigner.core.geometry.types import FloatArray
from trackdesigner.core.vehicle.params import GRAVITY_MPS2

MIN_THRUST_DIRECTION_MPS2 = 1e-6  # below this |f| the thrust direction is undefined
HEADING_FADE = 0.25
"""Where the thrust axis comes closer than asin(0.25) = 14.5 deg to the heading direction
(+-x_C), the heading's rotation fades linearly to zero (the heading is undefined on the axis)."""
TILT_LIMITED_MIN_MPS2 = 1e-3  # a tilt-bounded thrust vector keeps at least this length
FEEDFORWARD_MIN_THRUST_MPS2 = 1.0  # the rate feed-forward divides by max(|f|, this)


@njit(cache=True, nogil=True)
def rotation_zyx(yaw: float, pitch: float, roll: float) -> FloatArray:
    """``Rz(yaw) Ry(pitch) Rx(roll)`` (body -> world), 3x3; the arguments in the order of
    :func:`~trackdesigner.core.geometry.frames.quat_from_euler_zyx`."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    r = np.empty((3, 3))
    r[0, 0] = cy * cp
    r[0, 1] = cy * sp * sr - sy * cr
    r[0, 2] = cy * sp * cr + sy * sr
    r[1, 0] = sy * cp
    r[1, 1] = sy * sp * sr + cy * cr
    r[1, 2] = sy * sp * cr - cy * sr
    r[2, 0] = -sp
    r[2, 1] = cp * sr
    r[2, 2] = cp * cr
    return r


@njit(cache=True, nogil=True)
def desired_roll_pitch(accel_des: FloatArray, yaw: float) -> tuple[float, float]:
    """Roll and pitch (rad) that point body z along ``accel_des + g e_z`` (eq. 23-25; the
    paper's Euler form, singular at 90 deg roll: see :func:`desired_attitude`)."""
    fx, fy, fz = accel_des[0], accel_des[1], accel_des[2] + GRAVITY_MPS2
    norm = math.sqrt(fx * fx + fy * fy + fz * fz)
    if norm < MIN_THRUST_DIRECTION_MPS2:
        return 0.0, 0.0
    c, s = math.cos(yaw), math.sin(yaw)
    z1 = (c * fx + s * fy) / norm  # Rz(yaw)^T f / |f|
    z2 = (-s * fx + c * fy) / norm
    z3 = fz / norm
    roll = math.asin(min(1.0, max(-1.0, -z2)))
    pitch = math.atan2(z1, z3)
    return roll, pitch


@njit(cache=True, nogil=True)
def collective_thrust(accel_des: FloatArray, body_z: FloatArray, max_thrust_mps2: float,
                      min_thrust_mps2: float = 0.0) -> float:
    """Mass-normalised thrust (m/s^2): ``accel_des + g e_z`` projected on the current body z
    axis (world, unit), clipped to [min_thrust_mps2, max_thrust_mps2] (eq. 22)."""
    t = (accel_des[0] * body_z[0] + accel_des[1] * body_z[1]
         + (accel_des[2] + GRAVITY_MPS2) * body_z[2])
    return min(max(t, min_thrust_mps2), max_thrust_mps2)


@njit(cache=True, nogil=True)
def limit_tilt_into(accel: FloatArray, jerk: FloatArray, max_tilt_rad: float,
                    body_z: FloatArray, jerk_out: FloatArray) -> bool:
    """Bound the tilt of the thrust vector ``f = accel + g e_z`` (world, m/s^2) to
    ``max_tilt_rad`` in place, and write the rate of the bounded command into ``jerk_out``
    (3,) m/s^3 (``jerk`` the rate of ``accel``); True if it was bounded.

    Vertical first, as PX4's position controller: below a 90 deg limit with upward thrust
    (``f_z > 0``) the horizontal part of ``f`` is scaled down to ``f_z tan(max_tilt)`` (tilt
    = the limit, ``f_z`` kept); otherwise (no upward thrust, or a limit of 90 deg and more)
    ``f`` becomes its projection ``(f . d) d`` on the cone's edge ``d`` in its own vertical
    plane (what eq. 22's thrust would give along ``d``; at least ``TILT_LIMITED_MIN_MPS2``,
    so that the direction stays defined). Straight down (no horizontal part) the plane is the
    one of ``body_z`` (world, unit; else world x). ``max_tilt_rad >= pi``: no limit, the
    command is unchanged."""
    for j in range(3):
        jerk_out[j] = jerk[j]
    if max_tilt_rad >= math.pi:
        return False
    fx, fy, fz = accel[0], accel[1], accel[2] + GRAVITY_MPS2
    h = math.sqrt(fx * fx + fy * fy)
    if math.atan2(h, fz) <= max_tilt_rad:
        return False
    if h > 0.0:
        ux, uy = fx / h, fy / h
    else:
        bh = math.hypot(body_z[0], body_z[1])
        ux, uy = (body_z[0] / bh, body_z[1] / bh) if bh > 0.0 else (1.0, 0.0)
    jx, jy, jz = jerk[0], jerk[1], jerk[2]
    # u' = (j_h - (u . j_h) u) / |f_h|: the turn of the horizontal direction
    ju = ux * jx + uy * jy
    dux, duy = ((jx - ju * ux) / h, (jy - ju * uy) / h) if h > 0.0 else (0.0, 0.0)
    cl, sl = math.cos(max_tilt_rad), math.sin(max_tilt_rad)
    if fz > 0.0 and cl > 0.0:  # keep f_z, the horizontal part to f_z tan(limit)
        t = sl / cl
        k, dk = fz * t, jz * t
        accel[0], accel[1] = k * ux, k * uy
        jerk_out[0], jerk_out[1], jerk_out[2] = dk * ux + k * dux, dk * uy + k * duy, jz
        return True
    sp = cl * fz + sl * h  # f . d, d = cos(limit) e_z + sin(limit) u
    dsp = cl * jz + sl * ju  # (f . d)' = j . d (f . d' = 0)
    if sp < TILT_LIMITED_MIN_MPS2:
        sp, dsp = TILT_LIMITED_MIN_MPS2, 0.0
    accel[0], accel[1], accel[2] = sp * sl * ux, sp * sl * uy, sp * cl - GRAVITY_MPS2
    jerk_out[0] = dsp * sl * ux + sp * sl * dux
    jerk_out[1] = dsp * sl * uy + sp * sl * duy
    jerk_out[2] = dsp * cl
    return True


@njit(cache=True, nogil=True)
def _normalise(q: FloatArray) -> None:
    """Scale the quaternion ``q`` (4,) to unit length in place."""
    n = math.sqrt(q[0] ** 2 + q[1] ** 2 + q[2] ** 2 + q[3] ** 2)
    for j in range(4):
        q[j] /= n


@njit(cache=True, nogil=True)
def quat_multiply(a: FloatArray, b: FloatArray) -> FloatArray:
    """Hamilton product ``a (x) b`` of two wxyz quaternions, shape (4,)."""
    out = np.empty(4)
    out[0] = a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3]
    out[1] = a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2]
    out[2] = a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1]
    out[3] = a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0]
    return out


@njit(cache=True, nogil=True)
def quat_axes(q: FloatArray) -> FloatArray:
    """Rotation matrix (body -> world) of a unit wxyz quaternion, 3x3: columns are the body
    x, y, z axes in the world frame."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    r = np.empty((3, 3))
    r[0, 0] = 1.0 - 2.0 * (y * y + z * z)
    r[1, 0] = 2.0 * (x * y + w * z)
    r[2, 0] = 2.0 * (x * z - w * y)
    r[0, 1] = 2.0 * (x * y - w * z)
    r[1, 1] = 1.0 - 2.0 * (x * x + z * z)
    r[2, 1] = 2.0 * (y * z + w * x)
    r[0, 2] = 2.0 * (x * z + w * y)
    r[1, 2] = 2.0 * (y * z - w * x)
    r[2, 2] = 1.0 - 2.0 * (x * x + y * y)
    return r


@njit(cache=True, nogil=True)
def quat_from_zyx(yaw: float, pitch: float, roll: float) -> FloatArray:
    """wxyz quaternion of ``Rz(yaw) Ry(pitch) Rx(roll)`` (rad), not sign-normalised."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    q = np.empty(4)
    q[0] = cr * cp * cy + sr * sp * sy
    q[1] = sr * cp * cy - cr * sp * sy
    q[2] = cr * sp * cy + sr * cp * sy
    q[3] = cr * cp * sy - sr * sp * cy
    return q


@njit(cache=True, nogil=True)
def roll_pitch_of_quat(q: FloatArray) -> tuple[float, float]:
    """ZYX roll and pitch (rad; pitch in [-pi/2, pi/2]) of a unit wxyz quaternion, e.g. to
    log an attitude setpoint as Euler angles."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(min(1.0, max(-1.0, 2.0 * (w * y - x * z))))
    return roll, pitch


@njit(cache=True, nogil=True)
def heading_target(body_z: FloatArray, yaw: float) -> FloatArray:
    """The heading's target for the body x axis with thrust axis ``body_z`` (world, unit) and
    heading ``yaw`` (rad), unnormalised (3,), perpendicular to body_z: with
    ``z = a x_C + b y_C + c e_z`` (``x_C = (cos yaw, sin yaw, 0)``, ``y_C = e_z x x_C``),
    ``v = (c^2 + lam b^2) x_C - lam a b y_C - a c e_z``, ``lam = (1 - c^2)^2``.

    Upright and inverted (lam -> 0) it is ``c (c x_C - a e_z)``: the body x whose ZYX Euler
    yaw is ``yaw``; at horizontal thrust (lam = 1) it is ``x_C - (x_C . z) z``, the unit
    vector perpendicular to the thrust axis nearest to x_C. A polynomial in z, it is
    continuous everywhere and vanishes only where the thrust axis is +-x_C; its length
    (1 upright or inverted) measures how well the heading is defined."""
    cy, sy = math.cos(yaw), math.sin(yaw)
    a = cy * body_z[0] + sy * body_z[1]
    b = -sy * body_z[0] + cy * body_z[1]
    c = body_z[2]
    lam = (1.0 - c * c) ** 2
    kx, ky = c * c + lam * b * b, -lam * a * b
    v = np.empty(3)
    v[0] = kx * cy - ky * sy
    v[1] = kx * sy + ky * cy
    v[2] = -a * c
    return v


@njit(cache=True, nogil=True)
def heading_weight(body_z: FloatArray, yaw: float) -> float:
    """How much of the heading correction applies (0-1) with thrust axis ``body_z`` (world,
    unit) and heading ``yaw`` (rad): ``min(1, |heading_target| / HEADING_FADE)``."""
    v = heading_target(body_z, yaw)
    return min(1.0, math.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2) / HEADING_FADE)


@njit(cache=True, nogil=True)
def tilt_attitude(accel_des: FloatArray, q_ref: FloatArray) -> FloatArray:
    """The attitude (wxyz, unit, (4,)) nearest to ``q_ref`` (wxyz) whose body z is along
    ``f = accel_des + g e_z`` (m/s^2, world): q_ref turned by the smallest rotation taking
    its body z to ``f / |f|`` (below ``MIN_THRUST_DIRECTION_MPS2`` q_ref itself; for an
    exactly opposite f, half a turn about q_ref's body x). On q_ref's side of the double
    cover."""
    qn = math.sqrt(q_ref[0] ** 2 + q_ref[1] ** 2 + q_ref[2] ** 2 + q_ref[3] ** 2)
    qr = np.empty(4)
    for j in range(4):
        qr[j] = q_ref[j] / qn if qn > 0.0 else (1.0 if j == 0 else 0.0)
    r = quat_axes(qr)
    zr0, zr1, zr2 = r[0, 2], r[1, 2], r[2, 2]
    fx, fy, fz = accel_des[0], accel_des[1], accel_des[2] + GRAVITY_MPS2
    norm = math.sqrt(fx * fx + fy * fy + fz * fz)
    if norm < MIN_THRUST_DIRECTION_MPS2:
        return qr
    zd0, zd1, zd2 = fx / norm, fy / norm, fz / norm
    # q_t = (1 + c, zr x zd) normalised: the rotation by the angle between the axes
    c = zr0 * zd0 + zr1 * zd1 + zr2 * zd2
    qt = np.empty(4)
    if 1.0 + c > 1e-12:
        qt[0] = 1.0 + c
        qt[1] = zr1 * zd2 - zr2 * zd1
        qt[2] = zr2 * zd0 - zr0 * zd2
        qt[3] = zr0 * zd1 - zr1 * zd0
    else:  # exactly opposite: half a turn about q_ref's body x (perpendicular to its z)
        qt[0] = 0.0
        qt[1], qt[2], qt[3] = r[0, 0], r[1, 0], r[2, 0]
    _normalise(qt)
    q1 = quat_multiply(qt, qr)
    _normalise(q1)
    return q1


@njit(cache=True, nogil=True)
def desired_attitude(accel_des: FloatArray, yaw: float, q_ref: FloatArray) -> FloatArray:
    """Desired attitude (wxyz, body -> world, unit, shape (4,)) for the world acceleration
    ``accel_des`` (m/s^2) and heading ``yaw`` (rad), tilt first from ``q_ref`` (wxyz; the
    current attitude): :func:`tilt_attitude`, then the heading rotation about the new body z
    toward :func:`heading_target`, scaled by :func:`heading_weight` (a half turn exactly is
    always taken the positive way). On q_ref's side of the quaternion double cover."""
    q1 = tilt_attitude(accel_des, q_ref)
    r1 = quat_axes(q1)
    x0, x1, x2 = r1[0, 0], r1[1, 0], r1[2, 0]
    zd = r1[:, 2].copy()
    h = heading_target(zd, yaw)
    h0, h1, h2 = h[0], h[1], h[2]
    hn = math.sqrt(h0 * h0 + h1 * h1 + h2 * h2)
    if hn <= 1e-9:
        return q1
    sin_d = ((x1 * h2 - x2 * h1) * zd[0] + (x2 * h0 - x0 * h2) * zd[1]
             + (x0 * h1 - x1 * h0) * zd[2])
    cos_d = x0 * h0 + x1 * h1 + x2 * h2
    delta = math.atan2(sin_d, cos_d)
    if delta < -math.pi + 1e-9:  # the half turn: either way round, always the same one
        delta = math.pi
    alpha = min(1.0, hn / HEADING_FADE) * delta
    qy = np.empty(4)
    ca, sa = math.cos(0.5 * alpha), math.sin(0.5 * alpha)
    qy[0], qy[1], qy[2], qy[3] = ca, sa * zd[0], sa * zd[1], sa * zd[2]
    q = quat_multiply(qy, q1)
    _normalise(q)
    return q


@njit(cache=True, nogil=True)
def body_rate_feedforward(q: FloatArray, accel_des: FloatArray, accel_rate: FloatArray,
                          yaw: float, yaw_rate: float) -> FloatArray:
    """Body-rate feed-forward (3,) rad/s in the body frame of attitude ``q`` (wxyz): the
    rotation of the thrust direction ``z x f' / max(|f|, FEEDFORWARD_MIN_THRUST_MPS2)``
    (``f = accel_des + g e_z``, ``f' = accel_rate`` m/s^3, world) plus the heading rate
    ``yaw_rate z_z`` about z (faded by :func:`heading_weight`)."""
    fx, fy, fz = accel_des[0], accel_des[1], accel_des[2] + GRAVITY_MPS2
    norm = math.sqrt(fx * fx + fy * fy + fz * fz)
    out = np.zeros(3)
    if norm < MIN_THRUST_DIRECTION_MPS2:
        return out
    z = np.empty(3)
    z[0], z[1], z[2] = fx / norm, fy / norm, fz / norm
    inv = 1.0 / max(norm, FEEDFORWARD_MIN_THRUST_MPS2)
    j0, j1, j2 = accel_rate[0], accel_rate[1], accel_rate[2]
    yz = yaw_rate * z[2] * heading_weight(z, yaw)
    w0 = (z[1] * j2 - z[2] * j1) * inv + yz * z[0]
    w1 = (z[2] * j0 - z[0] * j2) * inv + yz * z[1]
    w2 = (z[0] * j1 - z[1] * j0) * inv + yz * z[2]
    r = quat_axes(q)
    for k in range(3):  # R^T w: world -> body
        out[k] = r[0, k] * w0 + r[1, k] * w1 + r[2, k] * w2
    return out


@njit(cache=True, nogil=True)
def acceleration_from_attitude(thrust_mps2: float, roll: float, pitch: float, yaw: float
                               ) -> FloatArray:
    """Inverse map: the world acceleration (m/s^2) of thrust ``thrust_mps2`` along the body z
    axis of attitude (roll, pitch, yaw), with gravity."""
    r = rotation_zyx(yaw, pitch, roll)
    a = thrust_mps2 * r[:, 2].copy()
    a[2] -= GRAVITY_MPS2
    return a


def flat_to_attitude(accel_des: FloatArray, yaw: float, body_z: FloatArray,
                     max_thrust_mps2: float) -> tuple[float, float, float, float]:
    """(thrust m/s^2, roll, pitch, yaw) for a desired acceleration and yaw, given the current
    body z axis (a convenience wrapper of the compiled functions; the Euler form, upright
    thrust only)."""
    a = np.ascontiguousarray(accel_des, dtype=float)
    roll, pitch = desired_roll_pitch(a, float(yaw))
    thrust = collective_thrust(a, np.ascontiguousarray(body_z, dtype=float), max_thrust_mps2)
    return thrust, roll, pitch, float(yaw)
