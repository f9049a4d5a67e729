"""The inner loops (paper Fig. 2): attitude PD -> body-rate PID -> mixer -> rigid body (compiled).

Frames and units as ``dynamics.py``: world z up, body x forward / y left / z up, quaternions
wxyz body -> world, SI units, radians.

* Attitude loop (every ``attitude_period_steps`` physics steps): the error on SO(3)
  ``q_err = q^-1 (x) q_des`` (body frame), split tilt first (Brescianini & D'Andrea's
  tilt-prioritised form) as ``q_err = q_tilt (x) q_yaw``: ``q_tilt`` about an axis in the body
  x-y plane (its scalar part >= 0, tilt errors up to 180 deg), ``q_yaw`` about body z. The
  error is ``e = (2 vec(q_tilt)_xy, 2 sign(q_yaw.w) q_yaw.z)`` (= the rotation vector for small
  errors, monotone up to 180 deg, yaw the shortest way round; for a pure tilt or a pure yaw
  error it is ``2 sign(q_err.w) vec(q_err)``). A large yaw error, which a vehicle with a low
  yaw-rate limit corrects slowly, never turns into roll or pitch commands. Then
  ``rate_sp = kp e + kd (ff - w) + ff`` with the body-rate feed-forward ``ff`` (3,), clipped
  per axis to ``max_rate_rad_s``. With ``attitude_error_sine`` (the cf21B_500's, as the
  Crazyflie firmware) the tilt and yaw parts are scaled by the cosines of their half angles.
* Rate loop (every step): ``e = rate_sp - w``; torque ``= J (kp e + ki int(e) + kd d) + w x J w``
  with the derivative on the measurement ``d = -(w - w_prev) / dt`` (no kick when the setpoint
  steps). Anti-windup: ``ki int(e)`` is clamped per axis to ``rate_integral_limit_rad_s2`` and
  the integrator is frozen while the mixer saturates. The PID's output (rad/s^2) is clipped per
  axis to ``max_angular_acceleration_rad_s2`` (inf for all presets but the cf21B_500).
* Mixer: ``w^2 = A^-1 [T, tau]``. When a rotor leaves ``[w_min^2, w_max^2]`` the priorities are
  roll/pitch torque (scaled down only if its spread alone exceeds the range), then collective
  thrust (shifted so roll/pitch fit; this raises thrust near zero, "air mode"), then yaw torque
  (scaled by the largest factor that fits). Output rotor commands are never NaN and lie in
  ``[w_min, w_max]``.

:func:`run_inner` is the runner the simulator calls once per outer-loop period; it takes the
desired world acceleration, its rate (the jerk feed-forward) and the heading with its rate, and
applies the flatness map at any attitude (``flatness.py``): within the period the command
moves on as ``a(tau) = a_des + jerk tau``, ``psi(tau) = psi_des + psi_rate tau`` (tau the time
since the call), bounded to the vehicle's tilt limit (:func:`~.flatness.limit_tilt_into`,
vertical first; a vehicle without one flies it as it is), the desired attitude is
:func:`~.flatness.desired_attitude` from the current attitude (tilt first, then heading) and
``ff`` is :func:`~.flatness.body_rate_feedforward`.
:func:`run_attitude` (Euler attitude + thrust commanded directly, ``ff = (0, 0, yaw_rate)``)
and :func:`run_rates` (body rates + thrust) are the same loop entered lower down, for tuning
and tests.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import NotRequired, TypedDict

import numpy as np
from numba import njit

from trackdesigner.core.geometry.types import FloatArray
from trackdesigner.core.vehicle import dynamics as dyn
from trackdesigner.core.vehicle.flatness import (
    body_rate_feedforward,
    collective_thrust,
    desired_attitude,
    limit_tilt_into,
    quat_axes,
    quat_from_zyx,
    roll_pitch_of_quat,
)
from trackdesigner.core.vehicle.params import CF21B_500, CRAZYFLIE, RACER, Vehicle

Vec3 = tuple[float, float, float]

# --- controller-state vector (new_inner_state) ----------------------------------------------
C_RATE_INT = 0  # integral of the rate error (3), rad
C_PREV_RATE = 3  # body rate at the previous step (3), rad/s
C_RATE_SP = 6  # current body-rate setpoint (3), rad/s
C_THRUST = 9  # current collective thrust command, N
C_STEP = 10  # physics steps taken (float); the attitude loop runs when it is 0 mod period
C_ROLL_SP = 11  # current roll setpoint (ZYX Euler of the attitude setpoint), rad
C_PITCH_SP = 12  # current pitch setpoint (ZYX Euler of the attitude setpoint), rad
C_SATURATED = 13  # 1.0 if the last mixer call saturated (freezes the integrator)
C_TILT_SP = 14  # tilt of the current attitude setpoint's body z, rad
CTRL_SIZE = 15

# --- log columns (log_out has shape (n_steps, LOG_SIZE), or (0, LOG_SIZE) to skip) ----------
LOG_THRUST = 0  # collective thrust command, N
LOG_RATE_SP = 1  # body-rate setpoint (3 columns), rad/s
LOG_ROTOR_CMD = 4  # rotor speed commands (4 columns), rad/s
LOG_ROLL_SP = 8  # roll setpoint, rad: ZYX Euler of the attitude setpoint (NaN under run_rates)
LOG_PITCH_SP = 9  # pitch setpoint, rad, likewise
LOG_TILT_SP = 10  # tilt of the attitude setpoint's body z from world z, rad (NaN, run_rates)
LOG_SATURATED = 11  # 1.0 if the mixer saturated (a rotor command at its min or max), else 0.0
LOG_SIZE = 12
LOG_COLUMNS = ("thrust_cmd_n", "rate_sp_x_rad_s", "rate_sp_y_rad_s", "rate_sp_z_rad_s",
               "rotor1_cmd_rad_s", "rotor2_cmd_rad_s", "rotor3_cmd_rad_s", "rotor4_cmd_rad_s",
               "roll_sp_rad", "pitch_sp_rad", "tilt_sp_rad", "saturated")
"""Names of the LOG_SIZE log columns, in order."""

# --- gains vector (pack_gains) ----------------------------------------------------------------
G_RATE_KP = 0  # (3) 1/s
G_RATE_KI = 3  # (3) 1/s^2
G_RATE_KD = 6  # (3) dimensionless
G_RATE_ILIM = 9  # (3) rad/s^2
G_ATT_KP = 12  # (3) 1/s
G_ATT_KD = 15  # (3) dimensionless
G_MAX_RATE = 18  # (3) rad/s
G_ATT_PERIOD = 21  # attitude period, physics steps (as float)
G_ATT_SINE = 22  # 1.0: the attitude error scaled by cos(angle / 2) (the firmware's sin law)
G_MAX_ANG_ACC = 23  # (3) bound on the rate PID's angular acceleration, rad/s^2 (inf: none)
GAINS_SIZE = 26

_MODE_ACCEL, _MODE_ATTITUDE, _MODE_RATES = 0, 1, 2
MODE_ACCEL = _MODE_ACCEL  # run_steps' mode for a world acceleration command


@dataclass(frozen=True)
class InnerLoopGains:
    """Attitude and body-rate loop gains, per body axis (x, y, z).

    The rate gains are in angular acceleration per rate error (the torque is ``J`` times the
    PID output), so they carry over between vehicles of similar motor lag:

    Attributes:
        rate_kp_per_s: Proportional gain, (rad/s^2)/(rad/s).
        rate_ki_per_s2: Integral gain, (rad/s^2)/rad.
        rate_kd: Derivative gain (on the measured rate), (rad/s^2)/(rad/s^2).
        rate_integral_limit_rad_s2: Bound on ``|ki int(e)|`` per axis, rad/s^2.
        attitude_kp_per_s: Attitude gain, (rad/s)/rad.
        attitude_kd: Attitude derivative gain on ``ff - w``, (rad/s)/(rad/s).
        max_rate_rad_s: Body-rate setpoint limit per axis, rad/s.
        attitude_period_steps: The attitude loop runs every this many physics steps. Default 2
            (500 Hz at 1 kHz physics): ~100x the attitude bandwidth (kp 25 1/s, ~4 Hz); steps
            with 1, 2 or 4 settle within 10 ms of each other (``tune_attitude.py --period``).
        attitude_error_sine: Scale the attitude error by ``cos(angle / 2)`` (tilt and yaw
            parts by their own angles), so that it grows as ``sin(angle)``, not as
            ``2 sin(angle / 2)``: the Crazyflie firmware's Mellinger error
            ``vee(R_des^T R - R^T R_des)``, weaker on large errors (0.83x at 68 deg).
        max_angular_acceleration_rad_s2: Bound per axis on the rate PID's output before the
            inertia (the firmware's clip of its torque command), rad/s^2; inf: none.
    """

    rate_kp_per_s: Vec3
    rate_ki_per_s2: Vec3
    rate_kd: Vec3
    rate_integral_limit_rad_s2: Vec3
    attitude_kp_per_s: Vec3
    attitude_kd: Vec3
    max_rate_rad_s: Vec3
    attitude_period_steps: int = 2
    attitude_error_sine: bool = False
    max_angular_acceleration_rad_s2: Vec3 = (math.inf, math.inf, math.inf)

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "attitude_error_sine":
                if not isinstance(value, bool):
                    raise ValueError(f"{f.name}: must be true or false, got {value!r}")
                continue
            if f.name == "max_angular_acceleration_rad_s2":
                vec = tuple(float(v) for v in value)
                if len(vec) != 3 or not all(v > 0 for v in vec):  # NaN fails too
                    raise ValueError(f"{f.name}: must be 3 positive numbers (inf: no bound), "
                                     f"got {value}")
                object.__setattr__(self, f.name, vec)
                continue
            if f.name == "attitude_period_steps":
                if isinstance(value, bool) or int(value) != value or value < 1:
                    raise ValueError(f"{f.name}: must be a positive integer, got {value!r}")
                object.__setattr__(self, f.name, int(value))
                continue
            vec = tuple(float(v) for v in value)
            if len(vec) != 3 or not all(math.isfinite(v) and v >= 0 for v in vec):
                raise ValueError(f"{f.name}: must be 3 finite non-negative numbers, got {value}")
            object.__setattr__(self, f.name, vec)
        if min(self.max_rate_rad_s) <= 0:
            raise ValueError("max_rate_rad_s: must be positive")


# Tuned with benchmarks/tune_attitude.py (step responses at 1 kHz): the rate loop first (rate
# steps < 5% overshoot, ki/kp = 1 1/s keeps the PI tail short), then the attitude kp/kd.
class _TunedGains(TypedDict):
    """The tuned ``InnerLoopGains`` fields of a preset (the rate limits are the vehicle's)."""

    rate_kp_per_s: Vec3
    rate_ki_per_s2: Vec3
    rate_kd: Vec3
    rate_integral_limit_rad_s2: Vec3
    attitude_kp_per_s: Vec3
    attitude_kd: Vec3
    attitude_error_sine: NotRequired[bool]
    max_angular_acceleration_rad_s2: NotRequired[Vec3]


_TUNED: dict[str, _TunedGains] = {
    "racer": _TunedGains(rate_kp_per_s=(200.0, 200.0, 200.0),
                         rate_ki_per_s2=(200.0, 200.0, 200.0),
                         rate_kd=(2.5, 2.5, 1.0), rate_integral_limit_rad_s2=(50.0, 50.0, 25.0),
                         attitude_kp_per_s=(25.0, 25.0, 25.0), attitude_kd=(0.1, 0.1, 0.0)),
    "crazyflie": _TunedGains(rate_kp_per_s=(200.0, 200.0, 200.0),
                             rate_ki_per_s2=(200.0, 200.0, 200.0),
                             rate_kd=(3.0, 3.0, 1.5), rate_integral_limit_rad_s2=(50.0, 50.0, 25.0),
                             attitude_kp_per_s=(25.0, 25.0, 25.0), attitude_kd=(0.2, 0.2, 0.0)),
}


def _mellinger_equivalent() -> _TunedGains:
    """crazyflow 0.4.0's Mellinger attitude loop for the cf21B_500 as our cascade (issue 24).

    crazyflow/control/mellinger/control.py ``_attitude2force_torque`` (lines 383-429): the
    torque in PWM units ``tau_pwm = -kR eR + kw (w_des - w) + ki_m int(-eR) + kd_omega d(w_des -
    w)/dt`` (no yaw derivative), with the firmware's ``eR = vee(R_des^T R - R^T R_des)``, i.e.
    twice the attitude error for small errors; roll/pitch PWM halved per motor
    (``force_torque_pwms2pwms``, line 437), ``pwm2force`` linear (``thrust_max / pwm_max`` N per
    PWM), the torque ``L`` (roll, pitch) or ``thrust2torque`` (yaw) times the mixed forces.
    Per PWM unit that is an angular acceleration ``c = 2 (thrust_max / pwm_max) L / J`` about
    x and y and ``4 (thrust_max / pwm_max) k_t / J_zz`` about z, ``k_t`` the plant's torque per
    newton at hover (the slopes of its rpm2torque over rpm2thrust at 15,900 rpm, 5.85e-3 m:
    the rotor speeds are solved with the controller's 5.94e-3, the plant turns them into
    torque with its curves). Our ``J (kp (kp_att e - w) + ki int(..) - kd dw/dt)`` matches
    it exactly with ``kp = c kw``, ``kp_att = 2 kR / kw``, ``kd = c kd_omega``, attitude kd
    0, and for yaw (crazyflow integrates the attitude error, we the rate error) approximately
    with ``ki = 2 c ki_m / kp_att``. Constants: control/mellinger/params.toml [cf21B_500] (lines
    121-152: kR (70000, 70000, 60000), kw (20000, 20000, 12000), ki_m (0, 0, 500), kd_omega
    (200, 200, 0), int_err_max (1, 1, 1500), pwm_max 65535, thrust_max 0.2 N, L 0.035355 m,
    thrust2torque 5.939e-3 m); dynamics/first_principles/params.toml [cf21B_500] (lines
    112-124: J, rpm2thrust, rpm2torque). Its two nonlinearities too: the error grows as
    ``sin(angle)`` (``attitude_error_sine``), and ``|tau_pwm|`` is clipped at torque_pwm_max
    32000 (params.toml line 139; ``c`` times it: 276 rad/s^2 roll, reached by steps above ~13
    deg). Both matter where the setpoint reverses: a 1 m step's pitch goes from +32 to -32 deg.
    """
    pwm_n = 0.2 / 65535.0  # thrust_max / pwm_max, N per PWM unit
    arm_m, (jxx, jyy, jzz) = 0.035355, CF21B_500.inertia_kg_m2
    rpm = 15899.876687344424  # hover on crazyflow's thrust curve (params.py)
    # d(torque)/d(thrust) of one rotor at hover: (k_t1 + 2 k_t2 rpm) / (k_f1 + 2 k_f2 rpm)
    torque_per_n = (1.65886356219615e-9 + 2 * 2.4693477924534137e-12 * rpm) / (
        -3.133427287299859e-7 + 2 * 4.407354891648379e-10 * rpm)  # 5.85e-3 m
    c = (2 * pwm_n * arm_m / jxx, 2 * pwm_n * arm_m / jyy, 4 * pwm_n * torque_per_n / jzz)
    k_r, k_w = (7e4, 7e4, 6e4), (2e4, 2e4, 1.2e4)
    ki_m, kd_w = (0.0, 0.0, 500.0), (200.0, 200.0, 0.0)
    int_max = (1.0, 1.0, 1500.0)
    torque_max = 32000.0  # torque_pwm_max, PWM units
    kp_att = tuple(2 * k_r[j] / k_w[j] for j in range(3))
    return _TunedGains(
        rate_kp_per_s=(c[0] * k_w[0], c[1] * k_w[1], c[2] * k_w[2]),
        rate_ki_per_s2=(0.0, 0.0, 2 * c[2] * ki_m[2] / kp_att[2]),
        rate_kd=(c[0] * kd_w[0], c[1] * kd_w[1], c[2] * kd_w[2]),
        rate_integral_limit_rad_s2=(0.0, 0.0, 2 * c[2] * ki_m[2] * int_max[2]),
        attitude_kp_per_s=(kp_att[0], kp_att[1], kp_att[2]), attitude_kd=(0.0, 0.0, 0.0),
        attitude_error_sine=True,
        max_angular_acceleration_rad_s2=(c[0] * torque_max, c[1] * torque_max,
                                         c[2] * torque_max))


_TUNED["cf21B_500"] = _mellinger_equivalent()
_PRESET_BY_NAME = {"racer": RACER, "crazyflie": CRAZYFLIE, "cf21B_500": CF21B_500}


def _scaled(v: Vec3, factor: float) -> Vec3:
    return (v[0] * factor, v[1] * factor, v[2] * factor)


def default_gains(vehicle: Vehicle) -> InnerLoopGains:
    """Gains tuned for the presets (the cf21B_500's: crazyflow's Mellinger attitude loop,
    :func:`_mellinger_equivalent`); other vehicles get the racer's scaled by motor lag.

    The rate-loop bandwidth is limited by the motor time constant ``tau_m``: for another
    vehicle the racer's gains are scaled by ``tau_racer / tau_m`` (kp, attitude kp),
    ``(tau_racer / tau_m)^2`` (ki); the rate limits are the vehicle's.
    """
    preset = _PRESET_BY_NAME.get(vehicle.name)
    if preset is not None and preset == vehicle:
        tuned = _TUNED[vehicle.name]
    else:
        s = RACER.motor_time_constant_s / vehicle.motor_time_constant_s
        r = _TUNED["racer"]
        tuned = r.copy()
        tuned["rate_kp_per_s"] = _scaled(r["rate_kp_per_s"], s**1)
        tuned["rate_ki_per_s2"] = _scaled(r["rate_ki_per_s2"], s**2)
        tuned["attitude_kp_per_s"] = _scaled(r["attitude_kp_per_s"], s**1)
    return InnerLoopGains(**tuned, max_rate_rad_s=vehicle.max_body_rates_rad_s)


def acceleration_lag_s(vehicle: Vehicle, gains: InnerLoopGains | None = None
                       ) -> tuple[float, float, float]:
    """How long the world acceleration takes to follow a command, per world axis (x, y, z), s:
    the time constant of the slowest pole of the linearised roll (x, y: the tilt) and of the
    motors (z: the thrust). Roll: ``tau_m s^3 + (1 + kd) s^2 + kp (1 + kd_att) s + kp kp_att``
    (rate loop without its integral, rotor lag ``tau_m``, rigid body). The outer loops' model
    of the inner loops (``default_gains`` if ``gains`` is None): 0.018 s horizontal for the
    racer, 0.128 s for the cf21B_500."""
    g = gains or default_gains(vehicle)
    tm = vehicle.motor_time_constant_s
    kp, kd, kpa, kda = (g.rate_kp_per_s[0], g.rate_kd[0], g.attitude_kp_per_s[0],
                        g.attitude_kd[0])
    roots = np.roots([tm, 1.0 + kd, kp * (1.0 + kda), kp * kpa])
    slowest = float(-np.max(roots.real))
    tilt = 1.0 / slowest if slowest > 0 else math.inf
    if not math.isfinite(tilt):
        raise ValueError(f"{vehicle.name}: the attitude loop is unstable (roll poles {roots})")
    return (tilt, tilt, tm)


def feedforward_lag_s(vehicle: Vehicle, gains: InnerLoopGains | None = None
                      ) -> tuple[float, float, float]:
    """How long the world acceleration takes to follow a *planned* command, per world axis
    (x, y, z), s: with the body rates of the command's jerk fed forward (as our inner loop
    does) the tilt follows the rate loop, not the attitude loop; its slowest pole's time
    constant, from ``tau_m s^2 + (1 + kd) s + kp`` (rate loop with the rotor lag, rigid
    body), horizontally; the motors' in z. 0.044 s horizontally for the cf21B_500 (the
    attitude loop's :func:`acceleration_lag_s`: 0.128 s), 0.011 s for the racer. Measured on
    the cf21B_500's lsy 2025/26 race line (the LQR, no observer): the net acceleration lags
    the command by about 0.01 s horizontally and 0.05 s vertically."""
    g = gains or default_gains(vehicle)
    tm = vehicle.motor_time_constant_s
    roots = np.roots([tm, 1.0 + g.rate_kd[0], g.rate_kp_per_s[0]])
    slowest = float(-np.max(roots.real))
    if not slowest > 0:
        raise ValueError(f"{vehicle.name}: the rate loop is unstable (poles {roots})")
    return (1.0 / slowest, 1.0 / slowest, tm)


def pack_gains(gains: InnerLoopGains) -> FloatArray:
    """The float64 gains vector, shape (GAINS_SIZE,), of the ``G_*`` layout above."""
    g = np.zeros(GAINS_SIZE)
    for start, value in (
            (G_RATE_KP, gains.rate_kp_per_s), (G_RATE_KI, gains.rate_ki_per_s2),
            (G_RATE_KD, gains.rate_kd), (G_RATE_ILIM, gains.rate_integral_limit_rad_s2),
            (G_ATT_KP, gains.attitude_kp_per_s), (G_ATT_KD, gains.attitude_kd),
            (G_MAX_RATE, gains.max_rate_rad_s)):
        g[start:start + 3] = value
    g[G_ATT_PERIOD] = gains.attitude_period_steps
    g[G_ATT_SINE] = 1.0 if gains.attitude_error_sine else 0.0
    g[G_MAX_ANG_ACC:G_MAX_ANG_ACC + 3] = gains.max_angular_acceleration_rad_s2
    return g


def new_inner_state() -> FloatArray:
    """A fresh controller state (zero integrator, zero setpoints, step counter 0)."""
    return np.zeros(CTRL_SIZE)


@njit(cache=True, nogil=True)
def _attitude_into(q: FloatArray, w: FloatArray, q_des: FloatArray, rate_ff: FloatArray,
                   gains: FloatArray, out: FloatArray) -> None:
    """Body-rate setpoint (rad/s) toward the attitude ``q_des`` (wxyz) from attitude q, rates
    w, with the body-frame rate feed-forward ``rate_ff`` (3,)."""
    dw, dx, dy, dz = q_des[0], q_des[1], q_des[2], q_des[3]
    aw, ax, ay, az = q[0], -q[1], -q[2], -q[3]  # q^-1 (unit q)
    ew = aw * dw - ax * dx - ay * dy - az * dz
    ex = aw * dx + dw * ax + ay * dz - az * dy
    ey = aw * dy + dw * ay + az * dx - ax * dz
    ez = aw * dz + dw * az + ax * dy - ay * dx
    # tilt first: q_err = q_tilt (x) q_yaw (body frame), q_tilt about an axis perpendicular
    # to body z (its w = n >= 0: tilt errors up to 180 deg), q_yaw = (ew, 0, 0, ez) / n
    n = math.sqrt(ew * ew + ez * ez)
    if n > 1e-12:
        tx, ty = (ew * ex - ey * ez) / n, (ew * ey + ex * ez) / n
        yaw_err = 2.0 * ez / n if ew >= 0.0 else -2.0 * ez / n
    else:  # a half turn about an axis in the body x-y plane: all tilt
        tx, ty, yaw_err = ex, ey, 0.0
    if gains[G_ATT_SINE] != 0.0:  # 2 sin(a/2) -> sin(a): times cos(a/2), tilt and yaw apart
        c_tilt = min(n, 1.0)
        c_yaw = abs(ew) / n if n > 1e-12 else 1.0
        tx, ty, yaw_err = tx * c_tilt, ty * c_tilt, yaw_err * c_yaw
    err = (2.0 * tx, 2.0 * ty, yaw_err)
    for j in range(3):
        ff = rate_ff[j]
        r = gains[G_ATT_KP + j] * err[j] + gains[G_ATT_KD + j] * (ff - w[j]) + ff
        lim = gains[G_MAX_RATE + j]
        out[j] = min(max(r, -lim), lim)


@njit(cache=True, nogil=True)
def attitude_control(q_wxyz: FloatArray, rates_rad_s: FloatArray, roll_des: float,
                     pitch_des: float, yaw_des: float, yaw_rate_ff: float, gains: FloatArray
                     ) -> FloatArray:
    """Body-rate setpoint (3,) rad/s: attitude PD on SO(3) toward the ZYX Euler attitude
    (rad) plus the yaw-rate feed-forward about body z."""
    out = np.empty(3)
    ff = np.zeros(3)
    ff[2] = yaw_rate_ff
    _attitude_into(q_wxyz, rates_rad_s, quat_from_zyx(yaw_des, pitch_des, roll_des), ff,
                   gains, out)
    return out


@njit(cache=True, nogil=True)
def attitude_control_quat(q_wxyz: FloatArray, rates_rad_s: FloatArray, q_des: FloatArray,
                          rate_ff_rad_s: FloatArray, gains: FloatArray) -> FloatArray:
    """Body-rate setpoint (3,) rad/s: attitude PD on SO(3) toward ``q_des`` (wxyz) plus the
    body-frame rate feed-forward (3,) rad/s."""
    out = np.empty(3)
    _attitude_into(q_wxyz, rates_rad_s, q_des, rate_ff_rad_s, gains, out)
    return out


@njit(cache=True, nogil=True)
def _rate_into(w: FloatArray, rate_sp: FloatArray, ctrl: FloatArray, dt_s: float,
               params: FloatArray, gains: FloatArray, out: FloatArray) -> None:
    """Body torque (N m) of the rate PID; updates the integrator and previous rate in ctrl."""
    first = ctrl[C_STEP] == 0.0
    frozen = ctrl[C_SATURATED] != 0.0
    for j in range(3):
        e = rate_sp[j] - w[j]
        ki = gains[G_RATE_KI + j]
        integ = ctrl[C_RATE_INT + j]
        if ki > 0.0:
            if not frozen:
                integ += e * dt_s
            bound = gains[G_RATE_ILIM + j] / ki
            integ = min(max(integ, -bound), bound)
        else:
            integ = 0.0
        ctrl[C_RATE_INT + j] = integ
        d = 0.0 if first else -(w[j] - ctrl[C_PREV_RATE + j]) / dt_s
        ctrl[C_PREV_RATE + j] = w[j]
        acc = gains[G_RATE_KP + j] * e + ki * integ + gains[G_RATE_KD + j] * d  # rad/s^2
        lim = gains[G_MAX_ANG_ACC + j]
        out[j] = min(max(acc, -lim), lim)
    ixx, iyy, izz = params[dyn.P_INERTIA], params[dyn.P_INERTIA + 1], params[dyn.P_INERTIA + 2]
    jwx, jwy, jwz = ixx * w[0], iyy * w[1], izz * w[2]
    out[0] = ixx * out[0] + (w[1] * jwz - w[2] * jwy)
    out[1] = iyy * out[1] + (w[2] * jwx - w[0] * jwz)
    out[2] = izz * out[2] + (w[0] * jwy - w[1] * jwx)


@njit(cache=True, nogil=True)
def rate_control(rates_rad_s: FloatArray, rate_sp_rad_s: FloatArray, ctrl: FloatArray,
                 dt_s: float, params: FloatArray, gains: FloatArray) -> FloatArray:
    """Body torque (3,) N m of the rate PID (updates ``ctrl``'s integrator and last rate)."""
    out = np.empty(3)
    _rate_into(rates_rad_s, rate_sp_rad_s, ctrl, dt_s, params, gains, out)
    return out


@njit(cache=True, nogil=True)
def _finite(value: float) -> float:
    """``value`` with NaN -> 0 and +-inf -> +-1e30 (the mixer's input guard)."""
    if value != value:
        return 0.0
    return min(max(value, -1e30), 1e30)


@njit(cache=True, nogil=True)
def _mix_into(thrust_n: float, torque: FloatArray, params: FloatArray, out: FloatArray) -> bool:
    """Rotor speed commands (rad/s) into ``out``; True if the mixer had to saturate."""
    lo = params[dyn.P_MIN_ROTOR] ** 2
    hi = params[dyn.P_MAX_ROTOR] ** 2
    t = _finite(thrust_n)
    tx, ty, tz = _finite(torque[0]), _finite(torque[1]), _finite(torque[2])
    c = np.empty(4)
    rp = np.empty(4)
    yw = np.empty(4)
    ok = True
    for i in range(4):
        row = dyn.P_MIXER + 4 * i
        c[i] = params[row]
        rp[i] = params[row + 1] * tx + params[row + 2] * ty
        yw[i] = params[row + 3] * tz
        u = c[i] * t + rp[i] + yw[i]
        out[i] = u
        if not (lo <= u <= hi):
            ok = False
    if ok:
        for i in range(4):
            out[i] = math.sqrt(out[i])
        return False
    # 1) roll/pitch: scale down only if their spread alone exceeds the range
    rmin, rmax = rp.min(), rp.max()
    if not (rmax - rmin <= hi - lo):
        s = (hi - lo) / (rmax - rmin) if rmax - rmin > 0.0 else 0.0
        for i in range(4):
            rp[i] *= s
    # 2) thrust: shift into the interval where roll/pitch fit
    t_lo, t_hi = -np.inf, np.inf
    for i in range(4):
        t_lo = max(t_lo, (lo - rp[i]) / c[i])
        t_hi = min(t_hi, (hi - rp[i]) / c[i])
    t = 0.5 * (t_lo + t_hi) if t_lo > t_hi else min(max(t, t_lo), t_hi)
    # 3) yaw: the largest fraction that still fits
    k = 1.0
    for i in range(4):
        b = c[i] * t + rp[i]
        if yw[i] > 0.0:
            k = min(k, (hi - b) / yw[i])
        elif yw[i] < 0.0:
            k = min(k, (lo - b) / yw[i])
    if not k > 0.0:
        k = 0.0
    for i in range(4):
        u = c[i] * t + rp[i] + k * yw[i]
        out[i] = math.sqrt(min(max(u, lo), hi))
    return True


@njit(cache=True, nogil=True)
def mix(thrust_n: float, torque_nm: FloatArray, params: FloatArray) -> FloatArray:
    """Rotor speed commands (4,) rad/s for collective thrust (N) and body torque (3,) N m."""
    out = np.empty(4)
    _mix_into(thrust_n, torque_nm, params, out)
    return out


@njit(cache=True, nogil=True)
def run_steps(x: FloatArray, ctrl: FloatArray, mode: int, target: FloatArray, yaw_rate_ff: float,
         n_steps: int, dt_s: float, params: FloatArray, gains: FloatArray, wind: FloatArray,
         path_out: FloatArray, log_out: FloatArray, state_out: FloatArray,
         jerk_ff: FloatArray, plant: FloatArray) -> FloatArray:
    """The shared loop (the simulator's compiled LQR path calls it directly); ``target`` is
    (ax, ay, az, yaw), (roll, pitch, yaw, T) or (w, T);
    ``jerk_ff`` (3,) the rate of the acceleration command (accel mode only). The loops use
    ``params`` (the vehicle they believe in), the rigid body ``plant`` (the one that flies:
    the same vector, or e.g. a heavier one)."""
    xs = x.copy()
    work = np.empty((5, dyn.STATE_SIZE))
    torque = np.empty(3)
    cmd = np.empty(4)
    rate_sp = ctrl[C_RATE_SP:C_RATE_SP + 3]
    accel = np.empty(3)
    jerk_cmd = np.empty(3)
    ff = np.zeros(3)
    period = max(1, int(gains[G_ATT_PERIOD]))
    mass, tmax = params[dyn.P_MASS], params[dyn.P_MAX_THRUST_MPS2]
    tmin = 4.0 * params[dyn.P_KF] * params[dyn.P_MIN_ROTOR] ** 2 / mass
    log = log_out.shape[0] > 0
    keep_states = state_out.shape[0] > 0
    for j in range(3):
        path_out[0, j] = xs[dyn.POS + j]
    for i in range(n_steps):
        q = xs[dyn.QUAT:dyn.QUAT + 4]
        w = xs[dyn.RATE:dyn.RATE + 3]
        if mode == _MODE_RATES:
            for j in range(3):
                lim = gains[G_MAX_RATE + j]
                rate_sp[j] = min(max(target[j], -lim), lim)
            ctrl[C_THRUST] = target[3]
            ctrl[C_ROLL_SP] = np.nan
            ctrl[C_PITCH_SP] = np.nan
            ctrl[C_TILT_SP] = np.nan
        elif int(ctrl[C_STEP]) % period == 0:
            if mode == _MODE_ACCEL:
                tau = i * dt_s
                for j in range(3):
                    accel[j] = target[j] + jerk_ff[j] * tau
                yaw = target[3] + yaw_rate_ff * tau
                r = quat_axes(q)
                # the thrust direction within the vehicle's tilt limit (none: unchanged)
                limit_tilt_into(accel, jerk_ff, params[dyn.P_MAX_TILT], r[:, 2].copy(),
                                jerk_cmd)
                ctrl[C_THRUST] = collective_thrust(accel, r[:, 2].copy(), tmax, tmin) * mass
                q_des = desired_attitude(accel, yaw, q)
                ff = body_rate_feedforward(q, accel, jerk_cmd, yaw, yaw_rate_ff)
            else:
                q_des = quat_from_zyx(target[2], target[1], target[0])
                ff[0], ff[1], ff[2] = 0.0, 0.0, yaw_rate_ff
                ctrl[C_THRUST] = target[3]
            roll, pitch = roll_pitch_of_quat(q_des)
            ctrl[C_ROLL_SP] = roll
            ctrl[C_PITCH_SP] = pitch
            ctrl[C_TILT_SP] = math.acos(min(1.0, max(-1.0, 1.0 - 2.0 * (
                q_des[1] * q_des[1] + q_des[2] * q_des[2]))))
            _attitude_into(q, w, q_des, ff, gains, rate_sp)
        _rate_into(w, rate_sp, ctrl, dt_s, params, gains, torque)
        sat = _mix_into(ctrl[C_THRUST], torque, params, cmd)
        ctrl[C_SATURATED] = 1.0 if sat else 0.0
        if log:
            log_out[i, LOG_THRUST] = ctrl[C_THRUST]
            for j in range(3):
                log_out[i, LOG_RATE_SP + j] = rate_sp[j]
            for j in range(4):
                log_out[i, LOG_ROTOR_CMD + j] = cmd[j]
            log_out[i, LOG_ROLL_SP] = ctrl[C_ROLL_SP]
            log_out[i, LOG_PITCH_SP] = ctrl[C_PITCH_SP]
            log_out[i, LOG_TILT_SP] = ctrl[C_TILT_SP]
            log_out[i, LOG_SATURATED] = ctrl[C_SATURATED]
        dyn.rk4_into(xs, cmd, wind[i], plant, dt_s, work, xs)
        for j in range(3):
            path_out[i + 1, j] = xs[dyn.POS + j]
        if keep_states:
            state_out[i, :] = xs
        ctrl[C_STEP] += 1.0
    return xs


@njit(cache=True, nogil=True)
def run_inner(x: FloatArray, ctrl: FloatArray, accel_des_world: FloatArray, yaw_des: float,
              yaw_rate_ff: float, n_steps: int, dt_s: float, params: FloatArray,
              gains: FloatArray, wind: FloatArray, path_out: FloatArray, log_out: FloatArray,
              state_out: FloatArray | None = None,
              jerk_ff: FloatArray | None = None,
              plant: FloatArray | None = None) -> FloatArray:
    """Fly ``n_steps`` physics steps of ``dt_s`` s toward a desired world acceleration.

    The command moves on within the call: ``a(tau) = accel_des_world + jerk_ff tau`` (m/s^2,
    world; ``jerk_ff`` (3,) m/s^3, default zeros) and ``psi(tau) = yaw_des + yaw_rate_ff
    tau`` (rad), tau the time since the call's first step. Every ``attitude_period_steps``
    steps (counted across calls by ``ctrl``): ``a`` bounded to the vehicle's tilt limit
    (``params[P_MAX_TILT]``, :func:`~.flatness.limit_tilt_into`: vertical first), thrust
    ``= collective_thrust(a, current body
    z, max_thrust, min_thrust) * mass`` (eq. 22), the attitude setpoint
    ``desired_attitude(a, psi, q)`` (tilt first, any attitude) and the body-rate
    feed-forward ``body_rate_feedforward(q, a, jerk_ff, psi, yaw_rate_ff)``, then the
    attitude PD. Every step: rate PID, mixer, RK4 with wind ``wind[i]`` (world, m/s; shape
    (n_steps, 3)). ``path_out`` (n_steps + 1, 3) gets the position at entry and after each
    step; ``log_out`` (n_steps, LOG_SIZE) the ``LOG_*`` columns (pass a (0, LOG_SIZE) array
    to skip); the optional ``state_out`` (n_steps, STATE_SIZE) the state after each step
    (omit it, or pass (0, STATE_SIZE), to skip). ``plant`` (PARAMS_SIZE,): the rigid body
    that flies when it differs from the one the loops are tuned for (``params``; None: the
    same), e.g. a mass error. Returns the new state; ``x`` is not modified, ``ctrl``
    (CTRL_SIZE,) is updated in place.
    """
    target = np.empty(4)
    target[:3] = accel_des_world
    target[3] = yaw_des
    jerk = np.zeros(3) if jerk_ff is None else jerk_ff
    body = params if plant is None else plant
    if state_out is None:
        return run_steps(x, ctrl, _MODE_ACCEL, target, yaw_rate_ff, n_steps, dt_s, params, gains,
                    wind, path_out, log_out, np.empty((0, dyn.STATE_SIZE)), jerk, body)
    return run_steps(x, ctrl, _MODE_ACCEL, target, yaw_rate_ff, n_steps, dt_s, params, gains, wind,
                path_out, log_out, state_out, jerk, body)


@njit(cache=True, nogil=True)
def run_attitude(x: FloatArray, ctrl: FloatArray, roll_des: float, pitch_des: float,
                 yaw_des: float, yaw_rate_ff: float, thrust_n: float, n_steps: int,
                 dt_s: float, params: FloatArray, gains: FloatArray, wind: FloatArray,
                 path_out: FloatArray, log_out: FloatArray) -> FloatArray:
    """As :func:`run_inner` with the attitude (ZYX Euler, rad) and collective thrust (N)
    commanded; the feed-forward is ``yaw_rate_ff`` about body z."""
    target = np.array([roll_des, pitch_des, yaw_des, thrust_n])
    return run_steps(x, ctrl, _MODE_ATTITUDE, target, yaw_rate_ff, n_steps, dt_s, params, gains,
                wind, path_out, log_out, np.empty((0, dyn.STATE_SIZE)), np.zeros(3), params)


@njit(cache=True, nogil=True)
def run_rates(x: FloatArray, ctrl: FloatArray, rate_sp_rad_s: FloatArray, thrust_n: float,
              n_steps: int, dt_s: float, params: FloatArray, gains: FloatArray,
              wind: FloatArray, path_out: FloatArray, log_out: FloatArray) -> FloatArray:
    """As :func:`run_inner` with the body-rate setpoint (3,) rad/s and thrust (N) commanded."""
    target = np.empty(4)
    target[:3] = rate_sp_rad_s
    target[3] = thrust_n
    return run_steps(x, ctrl, _MODE_RATES, target, 0.0, n_steps, dt_s, params, gains, wind,
                path_out, log_out, np.empty((0, dyn.STATE_SIZE)), np.zeros(3), params)
