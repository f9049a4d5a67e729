"""Quadrotor rigid-body dynamics with first-order motors, integrated by RK4 (compiled).

State vector ``x``, float64, shape ``(STATE_SIZE,) = (17,)``:

* ``x[POS:POS+3]``    position p, world frame (z up), m;
* ``x[VEL:VEL+3]``    velocity v, world frame, m/s;
* ``x[QUAT:QUAT+4]``  attitude q, unit quaternion wxyz, body -> world;
* ``x[RATE:RATE+3]``  body rates w, body frame (x forward, y left, z up), rad/s;
* ``x[ROTOR:ROTOR+4]`` rotor speeds w_i, rad/s (rotor order and layout of ``vehicle/params.py``).

Equations (``R`` = rotation of q, ``f_i = k_f w_i |w_i|``, ``v_r = v - wind``)::

    dp = v
    m dv = R (sum f_i) e_z - m g e_z - c |v_r| v_r - k_lin v_r
    dq = 0.5 q (x) (0, w)
    J dw = tau - w x (J w) - w x h_rot - |w| C w
    dw_i = (clip(cmd_i, w_min, w_max) - w_i) / tau_m

with the body torque ``tau = sum r_i x (0, 0, f_i) + e_z sum s_i (k_q w_i |w_i| + J_r dw_i)``
(``r_i`` rotor positions, ``s_i = ROTOR_YAW_SIGNS[i]``). A rotor with yaw sign ``s`` spins
about body z with angular velocity ``-s w_i`` (its drag reaction on the body is ``+s``), so
speeding up the ``s = +1`` rotors gives a *positive* body-z angular acceleration, both through
the drag torque and through the motor's spin-up reaction ``s J_r dw_i``. The rotors' summed
spin momentum ``h_rot = -J_r sum(s_i w_i) e_z`` gives the gyroscopic torque ``-w x h_rot``
(both rotor-inertia terms are absent from FlightGoggles' model, which neglects ``J_r``). The
aerodynamic moment uses the Euclidean norm ``|w|`` with a diagonal ``C`` (as FlightGoggles).

Ground contact (applied by :func:`rk4_step` after each step, not inside the derivative): the
ground is the plane z = 0. If the step ends below it, z is set to 0, a downward vertical
velocity is zeroed (perfectly inelastic, no bounce), and the horizontal velocity and the body
rates are multiplied by ``exp(-dt / T_f)`` (viscous friction with time constant ``T_f``,
``pack_vehicle(..., ground_friction_time_s=)``). The attitude is not constrained (no landing
gear model), so the ground only stops descent and bleeds off sliding and spinning.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import ArrayLike

from trackdesigner.core.geometry.frames import quat_from_euler_zyx
from trackdesigner.core.geometry.types import FloatArray
from trackdesigner.core.vehicle.params import (
    GRAVITY_MPS2,
    NO_TILT_LIMIT_RAD,
    ROTOR_YAW_SIGNS,
    Vehicle,
)

# --- state layout -----------------------------------------------------------------------------
POS = 0
"""Start of the position block (world, m)."""
VEL = 3
"""Start of the velocity block (world, m/s)."""
QUAT = 6
"""Start of the attitude quaternion block (wxyz, body -> world)."""
RATE = 10
"""Start of the body-rate block (body, rad/s)."""
ROTOR = 13
"""Start of the rotor-speed block (rad/s)."""
STATE_SIZE = 17

# --- parameter vector layout (pack_vehicle) -------------------------------------------------
P_MASS = 0  # kg
P_INERTIA = 1  # Ixx, Iyy, Izz (3 entries), kg m^2
P_KF = 4  # thrust coefficient, N/(rad/s)^2
P_KQ = 5  # torque coefficient, N m/(rad/s)^2
P_TAU_MOTOR = 6  # motor time constant, s
P_ROTOR_INERTIA = 7  # kg m^2
P_MIN_ROTOR = 8  # rad/s
P_MAX_ROTOR = 9  # rad/s
P_DRAG_QUAD = 10  # c, kg/m (F = -c |v_r| v_r)
P_DRAG_LIN = 11  # k_lin, kg/s (F = -k_lin v_r)
P_AERO_MOMENT = 12  # C_x, C_y, C_z (3 entries), N m/(rad/s)^2
P_GRAVITY = 15  # m/s^2
P_MAX_THRUST_MPS2 = 16  # mass-normalised max collective thrust, m/s^2
P_GROUND_FRICTION_TIME = 17  # T_f, s
P_ROTOR_POS = 18  # rotor (x, y) body positions, 4 x 2 row-major (8 entries), m
P_YAW_SIGNS = 26  # ROTOR_YAW_SIGNS (4 entries)
P_ALLOCATION = 30  # allocation matrix A (4 x 4 row-major): w^2 -> [T, tau_x, tau_y, tau_z]
P_MIXER = 46  # A^-1 (4 x 4 row-major): [T N, tau N m] -> w^2 (rad/s)^2
P_MAX_TILT = 62  # max_tilt_rad: the flatness map bounds the thrust direction's tilt (pi: none)
PARAMS_SIZE = 63

GROUND_FRICTION_TIME_S = 0.05
"""Default ground friction time constant T_f, s (sliding speed and spin decay by 1/e)."""


TILT_SETPOINT_FRACTION = 0.85
"""Of a declared tilt limit, the most the inner loop's attitude setpoint may tilt: the attitude
loop overshoots its setpoint where rotors saturate (the cf21B_500's lsy 2025/26 race line:
setpoints held at its 40 deg, flown to 44.5 deg), so the setpoint keeps this share and the
flight the limit."""


THRUST_HEADROOM_FRACTION = 0.1
"""Of the thrust range (max - min), what the loops keep at each end: a race line plans within
it (``margins.HEADROOM_FRACTION``), and under a tilt limit the MPC commands no less vertical
thrust than the floor plus it (``ControlLimits.thrust_floor_mps2``): near the rotors' floor the
attitude loop has no torque to stop a rotation."""


def setpoint_tilt_limit_rad(vehicle: Vehicle) -> float:
    """The tilt the inner loop bounds its thrust direction to, rad: ``TILT_SETPOINT_FRACTION``
    of a declared limit, pi (none) without one."""
    if not vehicle.tilt_limited:
        return NO_TILT_LIMIT_RAD
    return TILT_SETPOINT_FRACTION * vehicle.max_tilt_rad


def pack_vehicle(vehicle: Vehicle, *, ground_friction_time_s: float = GROUND_FRICTION_TIME_S
                 ) -> FloatArray:
    """The float64 parameter vector, shape (PARAMS_SIZE,), of the ``P_*`` layout above."""
    if not ground_friction_time_s > 0:
        raise ValueError("ground_friction_time_s must be positive")
    p = np.zeros(PARAMS_SIZE)
    p[P_MASS] = vehicle.mass_kg
    p[P_INERTIA:P_INERTIA + 3] = vehicle.inertia_kg_m2
    p[P_KF] = vehicle.thrust_coefficient_n_s2
    p[P_KQ] = vehicle.torque_coefficient_nm_s2
    p[P_TAU_MOTOR] = vehicle.motor_time_constant_s
    p[P_ROTOR_INERTIA] = vehicle.rotor_inertia_kg_m2
    p[P_MIN_ROTOR] = vehicle.min_rotor_speed_rad_s
    p[P_MAX_ROTOR] = vehicle.max_rotor_speed_rad_s
    p[P_DRAG_QUAD] = vehicle.drag_coefficient_kg_m
    p[P_DRAG_LIN] = vehicle.linear_drag_coefficient_kg_s
    p[P_AERO_MOMENT:P_AERO_MOMENT + 3] = vehicle.aero_moment_coefficient_nm_s2
    p[P_GRAVITY] = GRAVITY_MPS2
    p[P_MAX_THRUST_MPS2] = vehicle.max_thrust_mps2
    p[P_GROUND_FRICTION_TIME] = ground_friction_time_s
    p[P_ROTOR_POS:P_ROTOR_POS + 8] = vehicle.rotor_positions_m[:, :2].ravel()
    p[P_YAW_SIGNS:P_YAW_SIGNS + 4] = ROTOR_YAW_SIGNS
    alloc = vehicle.allocation_matrix
    p[P_ALLOCATION:P_ALLOCATION + 16] = alloc.ravel()
    p[P_MIXER:P_MIXER + 16] = np.linalg.inv(alloc).ravel()
    p[P_MAX_TILT] = setpoint_tilt_limit_rad(vehicle)
    return p


def hover_state(vehicle: Vehicle, position: ArrayLike = (0.0, 0.0, 0.0), yaw_rad: float = 0.0
                ) -> FloatArray:
    """At rest, level, heading ``yaw_rad``, at ``position`` (world, m), rotors at hover."""
    x = resting_state(vehicle, position, yaw_rad)
    x[ROTOR:ROTOR + 4] = vehicle.hover_rotor_speed_rad_s
    return x


def resting_state(vehicle: Vehicle, position: ArrayLike = (0.0, 0.0, 0.0), yaw_rad: float = 0.0
                  ) -> FloatArray:
    """At rest, level, heading ``yaw_rad``, at ``position`` (world, m), rotors at min speed."""
    x = np.zeros(STATE_SIZE)
    x[POS:POS + 3] = np.asarray(position, dtype=float).reshape(3)
    x[QUAT:QUAT + 4] = quat_from_euler_zyx(float(yaw_rad), 0.0, 0.0)
    x[ROTOR:ROTOR + 4] = vehicle.min_rotor_speed_rad_s
    return x


@njit(cache=True, nogil=True)
def _derivative_into(x: FloatArray, cmd: FloatArray, wind: FloatArray, params: FloatArray,
                     out: FloatArray) -> None:
    """Write dx/dt of state ``x`` (rotor commands ``cmd`` rad/s, wind world m/s) into ``out``."""
    m = params[P_MASS]
    ixx, iyy, izz = params[P_INERTIA], params[P_INERTIA + 1], params[P_INERTIA + 2]
    kf, kq = params[P_KF], params[P_KQ]
    jr = params[P_ROTOR_INERTIA]
    wmin, wmax = params[P_MIN_ROTOR], params[P_MAX_ROTOR]
    inv_tau = 1.0 / params[P_TAU_MOTOR]

    # rotors: first-order lag, thrusts and yaw reaction torques
    thrust = 0.0
    tx = 0.0
    ty = 0.0
    tz = 0.0
    spin = 0.0  # sum s_i w_i
    for i in range(4):
        wi = x[ROTOR + i]
        c = min(max(cmd[i], wmin), wmax)
        dwi = (c - wi) * inv_tau
        out[ROTOR + i] = dwi
        fi = kf * wi * abs(wi)
        s = params[P_YAW_SIGNS + i]
        thrust += fi
        tx += params[P_ROTOR_POS + 2 * i + 1] * fi  # y_i f_i
        ty -= params[P_ROTOR_POS + 2 * i] * fi  # -x_i f_i
        tz += s * (kq * wi * abs(wi) + jr * dwi)
        spin += s * wi

    qw, qx, qy, qz = x[QUAT], x[QUAT + 1], x[QUAT + 2], x[QUAT + 3]
    # body z axis in the world frame (third column of R)
    zx = 2.0 * (qx * qz + qw * qy)
    zy = 2.0 * (qy * qz - qw * qx)
    zz = 1.0 - 2.0 * (qx * qx + qy * qy)

    vx, vy, vz = x[VEL], x[VEL + 1], x[VEL + 2]
    rx, ry, rz = vx - wind[0], vy - wind[1], vz - wind[2]
    speed = math.sqrt(rx * rx + ry * ry + rz * rz)
    drag = params[P_DRAG_QUAD] * speed + params[P_DRAG_LIN]
    inv_m = 1.0 / m
    out[POS] = vx
    out[POS + 1] = vy
    out[POS + 2] = vz
    out[VEL] = (thrust * zx - drag * rx) * inv_m
    out[VEL + 1] = (thrust * zy - drag * ry) * inv_m
    out[VEL + 2] = (thrust * zz - drag * rz) * inv_m - params[P_GRAVITY]

    wx, wy, wz = x[RATE], x[RATE + 1], x[RATE + 2]
    out[QUAT] = 0.5 * (-qx * wx - qy * wy - qz * wz)
    out[QUAT + 1] = 0.5 * (qw * wx + qy * wz - qz * wy)
    out[QUAT + 2] = 0.5 * (qw * wy - qx * wz + qz * wx)
    out[QUAT + 3] = 0.5 * (qw * wz + qx * wy - qy * wx)

    h_rot = -jr * spin  # rotor spin momentum about body z
    wnorm = math.sqrt(wx * wx + wy * wy + wz * wz)
    jwx, jwy, jwz = ixx * wx, iyy * wy, izz * wz
    mx = tx - (wy * jwz - wz * jwy) - wy * h_rot - wnorm * params[P_AERO_MOMENT] * wx
    my = ty - (wz * jwx - wx * jwz) + wx * h_rot - wnorm * params[P_AERO_MOMENT + 1] * wy
    mz = tz - (wx * jwy - wy * jwx) - wnorm * params[P_AERO_MOMENT + 2] * wz
    out[RATE] = mx / ixx
    out[RATE + 1] = my / iyy
    out[RATE + 2] = mz / izz


@njit(cache=True, nogil=True)
def derivative(x: FloatArray, rotor_cmd_rad_s: FloatArray, wind_world_mps: FloatArray,
               params: FloatArray) -> FloatArray:
    """dx/dt, shape (17,), of state ``x`` under rotor commands (4,) rad/s and wind (3,)."""
    out = np.empty(STATE_SIZE)
    _derivative_into(x, rotor_cmd_rad_s, wind_world_mps, params, out)
    return out


@njit(cache=True, nogil=True)
def rk4_into(x: FloatArray, cmd: FloatArray, wind: FloatArray, params: FloatArray,
              dt_s: float, work: FloatArray, out: FloatArray) -> None:
    """:func:`rk4_step` without allocations, for compiled callers: the next state is written
    into ``out`` (which may be ``x`` itself); ``work`` is a (5, 17) scratch array."""
    k1, k2, k3, k4, tmp = work[0], work[1], work[2], work[3], work[4]
    n = STATE_SIZE
    _derivative_into(x, cmd, wind, params, k1)
    h2 = 0.5 * dt_s
    for j in range(n):
        tmp[j] = x[j] + h2 * k1[j]
    _derivative_into(tmp, cmd, wind, params, k2)
    for j in range(n):
        tmp[j] = x[j] + h2 * k2[j]
    _derivative_into(tmp, cmd, wind, params, k3)
    for j in range(n):
        tmp[j] = x[j] + dt_s * k3[j]
    _derivative_into(tmp, cmd, wind, params, k4)
    h6 = dt_s / 6.0
    for j in range(n):
        out[j] = x[j] + h6 * (k1[j] + 2.0 * (k2[j] + k3[j]) + k4[j])
    _finish_step(out, params, dt_s)


@njit(cache=True, nogil=True)
def _finish_step(x: FloatArray, params: FloatArray, dt_s: float) -> None:
    """Renormalise q, clip rotor speeds, apply ground contact (module docstring), in place."""
    qn = math.sqrt(x[QUAT] ** 2 + x[QUAT + 1] ** 2 + x[QUAT + 2] ** 2 + x[QUAT + 3] ** 2)
    for j in range(4):
        x[QUAT + j] /= qn
    wmin, wmax = params[P_MIN_ROTOR], params[P_MAX_ROTOR]
    for i in range(4):
        x[ROTOR + i] = min(max(x[ROTOR + i], wmin), wmax)
    if x[POS + 2] < 0.0:
        x[POS + 2] = 0.0
        if x[VEL + 2] < 0.0:
            x[VEL + 2] = 0.0
        keep = math.exp(-dt_s / params[P_GROUND_FRICTION_TIME])
        x[VEL] *= keep
        x[VEL + 1] *= keep
        for j in range(3):
            x[RATE + j] *= keep


@njit(cache=True, nogil=True)
def rk4_step(x: FloatArray, rotor_cmd: FloatArray, wind: FloatArray, params: FloatArray,
             dt_s: float) -> FloatArray:
    """The state after ``dt_s`` s of constant rotor commands (4,) rad/s and wind (3,) m/s.

    Classical RK4, then q renormalised, rotor speeds clipped to [min, max], ground contact.
    """
    work = np.empty((5, STATE_SIZE))
    out = np.empty(STATE_SIZE)
    rk4_into(x, rotor_cmd, wind, params, dt_s, work, out)
    return out
