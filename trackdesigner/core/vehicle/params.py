"""Quadrotor physical parameters, derived limits, and the built-in presets.

A :class:`Vehicle` holds physical parameters (SI units, radians) plus the operating limits the
planner and controllers respect. :class:`VehicleLimits` is the small subset the feasibility
check needs (``Vehicle.limits``).

Rotor layout (FlightGoggles' order, also gym-pybullet-drones' ``cf2x``): rotor ``i`` sits at
``(x, y) = (+L, +L), (-L, +L), (-L, -L), (+L, -L)`` in the body frame (x forward, y left,
z up), with ``L = arm_length_m`` the *per-axis* moment arm (FlightGoggles' ``moment_arm``, not
the centre-to-rotor distance, which is ``sqrt(2) * L``). Rotor ``i`` produces thrust
``k_f w_i^2`` along body z and yaw torque ``ROTOR_YAW_SIGNS[i] * k_q w_i^2``.

A vehicle JSON document is an object with exactly the keys of :class:`Vehicle`'s fields:
``name`` (str), ``mass_kg``, ``inertia_kg_m2`` ([Ixx, Iyy, Izz]), ``arm_length_m``,
``thrust_coefficient_n_s2`` (N/(rad/s)^2), ``torque_coefficient_nm_s2`` (N m/(rad/s)^2),
``motor_time_constant_s``, ``rotor_inertia_kg_m2``, ``max_rotor_speed_rad_s``,
``drag_coefficient_kg_m`` (quadratic: F = -c |v| v, world frame),
``aero_moment_coefficient_nm_s2`` ([x, y, z]: M = -|w| C w, body frame), ``max_tilt_rad``
(0 < tilt <= pi; pi: no tilt limit, the vehicle may fly inverted), ``max_body_rates_rad_s``
([roll, pitch, yaw]), ``max_speed_mps``; optional (default 0):
``linear_drag_coefficient_kg_s`` (F = -k v, world frame), ``min_rotor_speed_rad_s``,
``command_rate_hz`` (the rate at which the vehicle's high-level interface takes state setpoints,
e.g. lsy_drone_racing's 50 Hz state interface) and ``attitude_rate_hz`` (the rate of its onboard
attitude loop); 0 means not declared (the simulator's own rates apply).

Preset names: ``racer``, ``cpc``, ``cf21B_500`` (the Crazyflie 2.1 Brushless of the lsy drone
racing course, crazyflow's parameters), ``cf2x`` (the classic Crazyflie 2.x, Förster's
identification) and ``crazyflie``, an alias of ``cf2x``: the same object, whose ``name`` stays
``"crazyflie"`` (flight records and the tuned inner-loop gains keep that name).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from types import MappingProxyType
from typing import Any

import numpy as np

from trackdesigner.core.errors import InvalidVehicleError
from trackdesigner.core.geometry.types import FloatArray

GRAVITY_MPS2 = 9.81
"""Gravitational acceleration, m/s^2, along world -z."""

THRUST_SLEW_TIME_CONSTANTS = 5.0
"""Motor time constants the collective thrust takes across its whole range (a first-order
rotor is within 1 % of a step after 4.6 of them): :attr:`VehicleLimits.max_thrust_rate_mps3`."""

ROTOR_YAW_SIGNS = (-1.0, 1.0, -1.0, 1.0)
"""Sign of each rotor's reaction torque about body z (FlightGoggles / cf2x order)."""

_RPM2_TO_RAD2 = (30.0 / math.pi) ** 2  # coefficient per rpm^2 -> per (rad/s)^2

NO_TILT_LIMIT_RAD = math.pi
"""``max_tilt_rad`` of a vehicle without a tilt limit (it may fly at any attitude, inverted)."""


def _check_tilt(tilt_rad: float) -> None:
    """Refuse a tilt limit above pi (pi itself means no limit)."""
    if tilt_rad > NO_TILT_LIMIT_RAD:
        raise InvalidVehicleError(
            f"max_tilt_rad: {tilt_rad} exceeds pi (use pi, {NO_TILT_LIMIT_RAD:.6f}, for no "
            "tilt limit)")


DEFAULT_COMMAND_RATE_HZ = 50.0  # the simulator's outer (LQR) rate: a vehicle declaring none


@dataclass(frozen=True)
class VehicleLimits:
    """What the feasibility check compares a trajectory against (SI units, radians).

    Attributes:
        max_thrust_mps2: Largest mass-normalised collective thrust, m/s^2 (> g).
        max_tilt_rad: Largest angle between the thrust axis and world z, rad, in (0, pi];
            ``NO_TILT_LIMIT_RAD`` (pi) means none (:attr:`tilt_limited` is False).
        max_body_rate_rad_s: Largest roll/pitch rate magnitude (perpendicular to body z), rad/s.
        max_yaw_rate_rad_s: Largest rate about body z, rad/s.
        max_speed_mps: Largest speed, m/s.
        min_thrust_mps2: Smallest mass-normalised collective thrust, m/s^2 (< g).
        quadratic_drag_per_m: Drag coefficient over mass (drag accel = -k |v| v), 1/m.
        linear_drag_per_s: Linear drag coefficient over mass (drag accel = -k v), 1/s.
        max_thrust_rate_mps3: How fast the collective thrust can change, m/s^3 (inf: at once):
            the rotors' slew, ``THRUST_SLEW_TIME_CONSTANTS`` motor time constants for the
            whole range. Not in the feasibility check (the timings never ask for more than
            the simulator's rotors give); the race line plans to it, so that its thrust
            steps stay within what the rotors and the controllers follow.
        mixer_lever_m: What one rad/s^2 of roll/pitch angular acceleration costs the most
            loaded rotor, as collective-equivalent thrust (four times the rotor's share, so
            that it compares with ``max_thrust_mps2``), m: ``sqrt(2) max(Ixx, Iyy) / (L mass)``
            for the X layout at the worst yaw (``L`` the per-axis arm; rotor i carries
            ``T / 4 + (tau_x y_i - tau_y x_i) / (4 L^2)``, at most ``sqrt(2) |tau| / (4 L)``
            from the mean). Every rotor stays within its range when
            ``|f| + lever |alpha| <= max_thrust_mps2`` and ``|f| - lever |alpha| >=
            min_thrust_mps2``. 0: no mixer known (only the collective thrust is bounded).
            Not in the feasibility check (the yaw changes it: the bound is the worst case);
            the race line plans to it.
        response_lag_s: How far the vehicle's response lags its commands, s: the motor time
            constant plus half the command period (``command_rate_hz``; 0, not declared: the
            simulator's outer rate, ``DEFAULT_COMMAND_RATE_HZ``). 0: unknown. Not in the
            feasibility check; the race line's margins derive from it
            (:func:`~trackdesigner.core.planning.margins.race_margins`).
    """

    max_thrust_mps2: float
    max_tilt_rad: float
    max_body_rate_rad_s: float
    max_yaw_rate_rad_s: float
    max_speed_mps: float
    min_thrust_mps2: float = 0.0
    quadratic_drag_per_m: float = 0.0
    linear_drag_per_s: float = 0.0
    max_thrust_rate_mps3: float = math.inf
    mixer_lever_m: float = 0.0
    response_lag_s: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "max_thrust_rate_mps3" and value == math.inf:
                continue
            nonneg = f.name in ("min_thrust_mps2", "quadratic_drag_per_m", "linear_drag_per_s",
                                "mixer_lever_m", "response_lag_s")
            object.__setattr__(self, f.name, _check_number(f.name, value, allow_zero=nonneg))
        if not self.max_thrust_mps2 > GRAVITY_MPS2:
            raise InvalidVehicleError(
                f"max_thrust_mps2: {self.max_thrust_mps2} must exceed g = {GRAVITY_MPS2}")
        if not self.min_thrust_mps2 < GRAVITY_MPS2:
            raise InvalidVehicleError(
                f"min_thrust_mps2: {self.min_thrust_mps2} must be below g = {GRAVITY_MPS2}")
        _check_tilt(self.max_tilt_rad)

    @property
    def tilt_limited(self) -> bool:
        """True if ``max_tilt_rad`` bounds the tilt (below pi); False: any attitude."""
        return self.max_tilt_rad < NO_TILT_LIMIT_RAD


@dataclass(frozen=True)
class Vehicle:
    """A quadrotor's physical parameters and operating limits (see the module docstring)."""

    name: str
    mass_kg: float
    inertia_kg_m2: tuple[float, float, float]
    arm_length_m: float
    thrust_coefficient_n_s2: float
    torque_coefficient_nm_s2: float
    motor_time_constant_s: float
    rotor_inertia_kg_m2: float
    max_rotor_speed_rad_s: float
    drag_coefficient_kg_m: float
    aero_moment_coefficient_nm_s2: tuple[float, float, float]
    max_tilt_rad: float
    max_body_rates_rad_s: tuple[float, float, float]
    max_speed_mps: float
    linear_drag_coefficient_kg_s: float = 0.0
    min_rotor_speed_rad_s: float = 0.0
    command_rate_hz: float = 0.0
    attitude_rate_hz: float = 0.0

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise InvalidVehicleError(f"name: must be a non-empty string, got {self.name!r}")
        for f in fields(self):
            if f.name == "name":
                continue
            value = getattr(self, f.name)
            allow_zero = f.name in _NON_NEGATIVE
            checked: float | tuple[float, ...]
            if f.name in _VECTOR_FIELDS:
                if isinstance(value, str) or not hasattr(value, "__len__") or len(value) != 3:
                    raise InvalidVehicleError(f"{f.name}: must be a list of 3 numbers")
                checked = tuple(_check_number(f"{f.name}[{i}]", x, allow_zero=allow_zero)
                                for i, x in enumerate(value))
            else:
                checked = _check_number(f.name, value, allow_zero=allow_zero)
            object.__setattr__(self, f.name, checked)
        if self.min_rotor_speed_rad_s >= self.max_rotor_speed_rad_s:
            raise InvalidVehicleError("min_rotor_speed_rad_s: must be below max_rotor_speed_rad_s")
        if not self.thrust_to_weight > 1.0:
            raise InvalidVehicleError(
                f"max_rotor_speed_rad_s: thrust-to-weight {self.thrust_to_weight:.3f} <= 1, "
                "the vehicle cannot hover")
        if self.min_thrust_n >= self.weight_n:
            raise InvalidVehicleError(
                "min_rotor_speed_rad_s: minimum thrust exceeds the weight, cannot hover")
        _check_tilt(self.max_tilt_rad)

    # --- derived quantities ---------------------------------------------------------------
    @property
    def tilt_limited(self) -> bool:
        """True if ``max_tilt_rad`` bounds the tilt (below pi); False: any attitude."""
        return self.max_tilt_rad < NO_TILT_LIMIT_RAD

    @property
    def weight_n(self) -> float:
        """m g, newtons."""
        return self.mass_kg * GRAVITY_MPS2

    @property
    def max_thrust_n(self) -> float:
        """Collective thrust with every rotor at max speed, newtons."""
        return 4.0 * self.thrust_coefficient_n_s2 * self.max_rotor_speed_rad_s**2

    @property
    def min_thrust_n(self) -> float:
        """Collective thrust with every rotor at min speed, newtons."""
        return 4.0 * self.thrust_coefficient_n_s2 * self.min_rotor_speed_rad_s**2

    @property
    def max_thrust_mps2(self) -> float:
        """Mass-normalised max collective thrust, m/s^2."""
        return self.max_thrust_n / self.mass_kg

    @property
    def thrust_to_weight(self) -> float:
        """Max collective thrust over weight (dimensionless)."""
        return self.max_thrust_n / self.weight_n

    @property
    def hover_rotor_speed_rad_s(self) -> float:
        """Rotor speed at which the four rotors together carry the weight, rad/s."""
        return math.sqrt(self.weight_n / (4.0 * self.thrust_coefficient_n_s2))

    @property
    def rotor_positions_m(self) -> FloatArray:
        """Rotor hub positions in the body frame, shape (4, 3), metres."""
        ell = self.arm_length_m
        return np.array([[ell, ell, 0.0], [-ell, ell, 0.0], [-ell, -ell, 0.0], [ell, -ell, 0.0]])

    @property
    def allocation_matrix(self) -> FloatArray:
        """Map squared rotor speeds (rad/s)^2 to [thrust N, torque x, y, z N m], shape (4, 4)."""
        pos = self.rotor_positions_m
        kf, kq = self.thrust_coefficient_n_s2, self.torque_coefficient_nm_s2
        return np.array([
            np.full(4, kf),
            kf * pos[:, 1],
            -kf * pos[:, 0],
            kq * np.array(ROTOR_YAW_SIGNS),
        ])

    @property
    def max_torque_at_hover_nm(self) -> tuple[float, float, float]:
        """Largest body torque per axis while the collective thrust stays at m g, N m.

        Half the rotors speed up and half slow down by the same squared-speed step, limited by
        both the max and the min rotor speed.
        """
        w2_hover = self.hover_rotor_speed_rad_s**2
        step = min(self.max_rotor_speed_rad_s**2 - w2_hover,
                   w2_hover - self.min_rotor_speed_rad_s**2)
        roll_pitch = 4.0 * self.thrust_coefficient_n_s2 * self.arm_length_m * step
        return (roll_pitch, roll_pitch, 4.0 * self.torque_coefficient_nm_s2 * step)

    @property
    def max_angular_accel_rad_s2(self) -> tuple[float, float, float]:
        """Torque authority at hover over inertia, per body axis, rad/s^2."""
        torque = self.max_torque_at_hover_nm
        inertia = self.inertia_kg_m2
        return (torque[0] / inertia[0], torque[1] / inertia[1], torque[2] / inertia[2])

    def _level_speed_for_drag(self, force_n: float) -> float:
        """Level-flight speed (m/s) at which the drag ``c v^2 + k v`` equals ``force_n`` N;
        ``inf`` without drag."""
        c, k = self.drag_coefficient_kg_m, self.linear_drag_coefficient_kg_s
        if c > 0:
            return (-k + math.sqrt(k * k + 4.0 * c * force_n)) / (2.0 * c)
        return force_n / k if k > 0 else math.inf

    def level_speed_at_thrust_fraction_mps(self, fraction: float) -> float:
        """Steady level-flight speed (m/s) at which drag needs ``fraction`` (0-1] of the max
        collective thrust: ``c v^2 + k v = sqrt((fraction T_max)^2 - (m g)^2)`` (the thrust's
        horizontal part against the drag, its vertical part against gravity); 0 if that
        thrust cannot even carry the weight, ``inf`` without drag."""
        thrust = fraction * self.max_thrust_n
        if thrust <= self.weight_n:
            return 0.0
        return self._level_speed_for_drag(math.sqrt(thrust**2 - self.weight_n**2))

    @property
    def level_speed_at_max_thrust_mps(self) -> float:
        """Top speed in steady level flight, m/s: the drag takes all the thrust that gravity
        leaves (``c v^2 + k v = sqrt(T_max^2 - (m g)^2)``, no authority left); ``inf``
        without drag."""
        return self.level_speed_at_thrust_fraction_mps(1.0)

    @property
    def level_speed_at_max_tilt_mps(self) -> float:
        """Steady level-flight speed at which drag needs the whole tilt budget or the whole
        thrust, whichever comes first, m/s.

        Solves ``c v^2 + k v = m g tan(max_tilt)`` below a 90 deg tilt limit, and is
        :attr:`level_speed_at_max_thrust_mps` beyond (level flight never needs more than
        90 deg); ``inf`` without drag.
        """
        by_thrust = self.level_speed_at_max_thrust_mps
        if self.max_tilt_rad >= math.pi / 2:
            return by_thrust
        by_tilt = self._level_speed_for_drag(self.weight_n * math.tan(self.max_tilt_rad))
        return min(by_tilt, by_thrust)

    @property
    def limits(self) -> VehicleLimits:
        """The limits the feasibility check uses (drag included, mass-normalised)."""
        rates = self.max_body_rates_rad_s
        return VehicleLimits(
            max_thrust_mps2=self.max_thrust_mps2,
            max_tilt_rad=self.max_tilt_rad,
            max_body_rate_rad_s=min(rates[0], rates[1]),
            max_yaw_rate_rad_s=rates[2],
            max_speed_mps=self.max_speed_mps,
            min_thrust_mps2=self.min_thrust_n / self.mass_kg,
            quadratic_drag_per_m=self.drag_coefficient_kg_m / self.mass_kg,
            linear_drag_per_s=self.linear_drag_coefficient_kg_s / self.mass_kg,
            max_thrust_rate_mps3=(self.max_thrust_n - self.min_thrust_n) / self.mass_kg
            / (THRUST_SLEW_TIME_CONSTANTS * self.motor_time_constant_s),
            mixer_lever_m=math.sqrt(2.0) * max(self.inertia_kg_m2[0], self.inertia_kg_m2[1])
            / (self.arm_length_m * self.mass_kg),
            response_lag_s=self.response_lag_s,
        )

    @property
    def response_lag_s(self) -> float:
        """The motor time constant plus half the command period, s (``command_rate_hz``, or
        ``DEFAULT_COMMAND_RATE_HZ`` where it is not declared): how far the vehicle's thrust
        lags a command."""
        rate = self.command_rate_hz if self.command_rate_hz > 0 else DEFAULT_COMMAND_RATE_HZ
        return self.motor_time_constant_s + 0.5 / rate


_VECTOR_FIELDS = frozenset({"inertia_kg_m2", "aero_moment_coefficient_nm_s2",
                            "max_body_rates_rad_s"})
_NON_NEGATIVE = frozenset({"rotor_inertia_kg_m2", "drag_coefficient_kg_m",
                           "aero_moment_coefficient_nm_s2", "linear_drag_coefficient_kg_s",
                           "min_rotor_speed_rad_s", "command_rate_hz", "attitude_rate_hz"})
_FIELD_NAMES = tuple(f.name for f in fields(Vehicle))
_OPTIONAL_FIELDS = frozenset({"linear_drag_coefficient_kg_s", "min_rotor_speed_rad_s",
                              "command_rate_hz", "attitude_rate_hz"})


def _check_number(key: str, value: object, *, allow_zero: bool = False) -> float:
    """``value`` as a finite float (positive, or non-negative if ``allow_zero``), else raise."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise InvalidVehicleError(f"{key}: must be a number, got {value!r}")
    x = float(value)
    if not math.isfinite(x):
        raise InvalidVehicleError(f"{key}: must be finite, got {x}")
    if x < 0 or (x == 0 and not allow_zero):
        raise InvalidVehicleError(
            f"{key}: must be {'non-negative' if allow_zero else 'positive'}, got {x}")
    return x


# --- presets --------------------------------------------------------------------------------
_FG = "FlightGoggles drone.yaml (flightgoggles_uav_dynamics), mit-aera/FlightGoggles"
_FORSTER = ("Förster 2015, 'System identification of the Crazyflie 2.0 nano quadrocopter', "
            "ETH Zurich BSc thesis, doi:10.3929/ethz-b-000214143, as tabulated in "
            "gym-pybullet-drones assets/cf2x.urdf")

RACER = Vehicle(
    name="racer",
    mass_kg=1.0,
    inertia_kg_m2=(0.0049, 0.0049, 0.0069),
    arm_length_m=0.08,
    thrust_coefficient_n_s2=1.91e-6,
    torque_coefficient_nm_s2=2.6e-7,
    motor_time_constant_s=0.02,
    rotor_inertia_kg_m2=6.62e-6,
    max_rotor_speed_rad_s=2200.0,
    drag_coefficient_kg_m=0.1,
    aero_moment_coefficient_nm_s2=(0.003, 0.003, 0.003),
    max_tilt_rad=NO_TILT_LIMIT_RAD,
    max_body_rates_rad_s=(10.0, 10.0, 5.0),
    max_speed_mps=15.2,
)

_CF_MASS_KG = 0.027
_CF_KF = 3.16e-10 * _RPM2_TO_RAD2  # 2.88e-8 N/(rad/s)^2
_CF_HOVER_W = math.sqrt(_CF_MASS_KG * GRAVITY_MPS2 / (4.0 * _CF_KF))

CRAZYFLIE = Vehicle(
    name="crazyflie",
    mass_kg=_CF_MASS_KG,
    inertia_kg_m2=(1.4e-5, 1.4e-5, 2.17e-5),
    arm_length_m=0.0397 / math.sqrt(2.0),
    thrust_coefficient_n_s2=_CF_KF,
    torque_coefficient_nm_s2=7.94e-12 * _RPM2_TO_RAD2,  # 7.24e-10 N m/(rad/s)^2
    motor_time_constant_s=0.025,
    rotor_inertia_kg_m2=0.0005 * (0.0225**2 + 0.007**2) / 12.0,  # 2.3e-8
    max_rotor_speed_rad_s=math.sqrt(2.25) * _CF_HOVER_W,  # thrust-to-weight 2.25
    drag_coefficient_kg_m=0.0,
    aero_moment_coefficient_nm_s2=(0.0, 0.0, 0.0),
    max_tilt_rad=math.radians(45.0),
    max_body_rates_rad_s=(10.0, 10.0, 3.5),
    max_speed_mps=30.0 / 3.6,
    linear_drag_coefficient_kg_s=9.1785e-7 * 4.0 * _CF_HOVER_W,  # 5.6e-3
)

_CPC = ("rpg_time_optimal quads/quad.yaml (uzh-rpg/rpg_time_optimal, commit "
        "f5541b6d9d3dee563e01a64ec1994b8ed6c0076c; the quadrotor of Foehn et al. 2021, "
        "'Time-optimal planning for quadrotor waypoint flight', Science Robotics)")
_CPC_MASS_KG = 0.85
_CPC_TWR = 3.3
_CPC_MAX_ROTOR_W = 3000.0  # rad/s; only k_f w_max^2 (6.879 N per rotor) is given
_CPC_KF = _CPC_TWR * _CPC_MASS_KG * GRAVITY_MPS2 / 4.0 / _CPC_MAX_ROTOR_W**2  # 7.64e-7

CPC = Vehicle(
    name="cpc",
    mass_kg=_CPC_MASS_KG,
    inertia_kg_m2=(0.001, 0.001, 0.0017),
    arm_length_m=0.15 / math.sqrt(2.0),
    thrust_coefficient_n_s2=_CPC_KF,
    torque_coefficient_nm_s2=0.05 * _CPC_KF,
    motor_time_constant_s=0.02,
    rotor_inertia_kg_m2=0.0,
    max_rotor_speed_rad_s=_CPC_MAX_ROTOR_W,
    drag_coefficient_kg_m=0.0,
    aero_moment_coefficient_nm_s2=(0.0, 0.0, 0.0),
    max_tilt_rad=NO_TILT_LIMIT_RAD,
    max_body_rates_rad_s=(15.0, 15.0, 0.3),
    max_speed_mps=30.0,
)

# The lsy drone racing course's Crazyflie 2.1 Brushless, as crazyflow 0.4.0 simulates it
# (first-principles dynamics; the issue-24 measurements used this release). crazyflow's thrust
# and torque are quadratic polynomials of the rotor speed in rpm with a linear term, and its
# rotor dynamics are asymmetric and speed-dependent; ours are k w^2 and one first-order lag,
# fitted below where the flight depends on them (max and min thrust exact, the lag at hover).
_CFW = ("crazyflow 0.4.0 (PyPI, crazyflow-0.4.0-py3-none-any.whl sha256 db6d6041...cf0d1; "
        "utiasDSL/crazyflow) crazyflow/dynamics/first_principles/params.toml, table [cf21B_500]")
_LSY = ("utiasDSL/lsy_drone_racing commit eb891d061cea7bb881b969784a6bdd953c0d4720 "
        "config/level2.toml")
_CFB_MASS_KG = 0.0434  # params.toml line 113
_CFB_THRUST_MAX_N = 0.2  # per rotor, line 120
_CFB_THRUST_MIN_N = 0.02136263065537499  # per rotor, line 119
_CFB_RPM2THRUST = (0.0, -3.133427287299859e-7, 4.407354891648379e-10)  # N, by power; line 123
_CFB_RPM2TORQUE = (0.0, 1.65886356219615e-9, 2.4693477924534137e-12)  # N m, by power; line 124
_CFB_ROTOR_DYN = (13.996001897562685, 0.00011093207920685363,  # spin-up: 1/s, 1/(s rpm)
                  5.933168530682111, 0.00031951312393561264)  # spin-down; line 125
_RPM_TO_RAD_S = math.pi / 30.0


def _cfb_rpm_at(thrust_n: float) -> float:
    """crazyflow's rotor speed (rpm) giving ``thrust_n`` N on its cf21B_500 thrust curve."""
    _, k1, k2 = _CFB_RPM2THRUST
    return (-k1 + math.sqrt(k1 * k1 + 4.0 * k2 * thrust_n)) / (2.0 * k2)


def _cfb_poly(coef: tuple[float, float, float], rpm: float) -> float:
    return coef[0] + coef[1] * rpm + coef[2] * rpm * rpm


_CFB_HOVER_RPM = _cfb_rpm_at(_CFB_MASS_KG * GRAVITY_MPS2 / 4.0)  # 15,900 rpm
_CFB_MAX_W = _cfb_rpm_at(_CFB_THRUST_MAX_N) * _RPM_TO_RAD_S  # 2268.3 rad/s (21,661 rpm)
_CFB_KF = _CFB_THRUST_MAX_N / _CFB_MAX_W**2  # 3.887e-8 N/(rad/s)^2
_CFB_TORQUE_PER_THRUST_M = (_cfb_poly(_CFB_RPM2TORQUE, _CFB_HOVER_RPM)
                            / _cfb_poly(_CFB_RPM2THRUST, _CFB_HOVER_RPM))  # 6.11e-3 m
# d(rpm)/dt = a (c - r) + b (c^2 - r^2): the small-signal time constant at r is 1 / (a + 2 b r)
_CFB_TAU_UP_S = 1.0 / (_CFB_ROTOR_DYN[0] + 2.0 * _CFB_ROTOR_DYN[1] * _CFB_HOVER_RPM)  # 0.0571
_CFB_TAU_DOWN_S = 1.0 / (_CFB_ROTOR_DYN[2] + 2.0 * _CFB_ROTOR_DYN[3] * _CFB_HOVER_RPM)  # 0.0621

CF21B_500 = Vehicle(
    name="cf21B_500",
    mass_kg=_CFB_MASS_KG,
    inertia_kg_m2=(25e-6, 28e-6, 49e-6),
    arm_length_m=0.035355,
    thrust_coefficient_n_s2=_CFB_KF,
    torque_coefficient_nm_s2=_CFB_TORQUE_PER_THRUST_M * _CFB_KF,  # 2.38e-10
    motor_time_constant_s=0.5 * (_CFB_TAU_UP_S + _CFB_TAU_DOWN_S),  # 0.0596
    rotor_inertia_kg_m2=38.93e-9,
    max_rotor_speed_rad_s=_CFB_MAX_W,
    drag_coefficient_kg_m=0.0,
    aero_moment_coefficient_nm_s2=(0.0, 0.0, 0.0),
    max_tilt_rad=math.radians(40.0),
    max_body_rates_rad_s=(10.0, 10.0, 3.5),
    max_speed_mps=30.0 / 3.6,
    linear_drag_coefficient_kg_s=0.021643637770852733,
    min_rotor_speed_rad_s=math.sqrt(_CFB_THRUST_MIN_N / _CFB_KF),  # 741.3 rad/s
    command_rate_hz=50.0,
    attitude_rate_hz=500.0,
)

CF2X = CRAZYFLIE
"""The classic Crazyflie 2.x (Förster's identification): ``crazyflie`` is the same object."""

PRESETS: MappingProxyType[str, Vehicle] = MappingProxyType(
    {"racer": RACER, "crazyflie": CRAZYFLIE, "cf2x": CF2X, "cpc": CPC, "cf21B_500": CF21B_500})

_CF21B_500_SOURCES = MappingProxyType({
    "mass_kg": f"{_CFW}: mass = 0.0434 (line 113; drone-models 0.1.0, commit 77f04ab, "
               "data/params.toml: 0.04338)",
    "inertia_kg_m2": f"{_CFW}: J = diag(25e-6, 28e-6, 49e-6) (lines 114-118)",
    "arm_length_m": f"{_CFW}: L = 0.035355, 'distance of the motors to the body axes', i.e. "
                    "the per-axis arm (line 121; 0.05 m centre to rotor)",
    "thrust_coefficient_n_s2": f"{_CFW}: thrust_max = 0.2 N per motor (line 120) on rpm2thrust "
                               "= [0, -3.133e-7, 4.407e-10] N by power of rpm (line 123) is "
                               "21,661 rpm = 2268.3 rad/s; k_f = 0.2 / 2268.3^2 = 3.887e-8 "
                               "(our k w^2 has no linear term: max thrust exact, hover at "
                               "1654.8 against crazyflow's 1665.0 rad/s, 0.6 % apart)",
    "torque_coefficient_nm_s2": f"{_CFW}: rpm2torque = [0, 1.659e-9, 2.469e-12] (line 124) over "
                                "rpm2thrust at hover (15,900 rpm) is 6.11e-3 m of torque per "
                                "newton; k_q = 6.11e-3 k_f = 2.38e-10 (crazyflow's Mellinger "
                                "mixer assumes thrust2torque 5.94e-3, control/mellinger/"
                                "params.toml line 128)",
    "motor_time_constant_s": f"{_CFW}: rotor_dyn_coef = [13.996, 1.109e-4, 5.933, 3.195e-4] "
                             "(line 125), d(rpm)/dt = a (c - r) + b (c^2 - r^2) up / down; at "
                             "hover (15,900 rpm) the small-signal time constants are 1 / (a + "
                             "2 b r) = 0.0571 s up and 0.0621 s down, their mean 0.0596 s (one "
                             "symmetric lag here; from 0.064/0.094 s at min to 0.053/0.051 s "
                             "at max thrust)",
    "rotor_inertia_kg_m2": f"{_CFW}: prop_inertia = 38.93e-9 (line 122)",
    "max_rotor_speed_rad_s": f"{_CFW}: thrust_max 0.2 N per motor (line 120) on the thrust "
                             "curve: 21,661 rpm = 2268.3 rad/s (thrust-to-weight 1.879)",
    "drag_coefficient_kg_m": f"{_CFW}: no quadratic drag term (0)",
    "aero_moment_coefficient_nm_s2": f"{_CFW}: no aerodynamic moment (0)",
    "max_tilt_rad": "design choice, 40 deg: crazyflow's state interface and lsy_drone_racing's "
                    "attitude action space (race_core.py build_action_space: roll and pitch "
                    "within +-pi/2) bound nothing tighter; 40 deg is the largest whole degree "
                    "at which level flight (1.31 g) leaves 30 % of the 1.88 g max thrust, "
                    "the headroom every tilt-limited preset keeps",
    "max_body_rates_rad_s": "design choice as cf2x: 10 rad/s roll/pitch, 3.5 rad/s yaw; the "
                            "torque authority at hover (~480 rad/s^2 roll) reaches 10 rad/s in "
                            "0.02 s",
    "max_speed_mps": "design choice as cf2x (gym-pybullet-drones' 30 km/h, 8.33 m/s); level "
                     "flight at it needs 60 % of the max thrust against the linear drag",
    "linear_drag_coefficient_kg_s": f"{_CFW}: drag_matrix diag(-0.02164, -0.02164, -0.02477) "
                                    "N/(m/s) in the body frame (lines 131-135); the horizontal "
                                    "0.02164 here, isotropic in the world frame (the vertical "
                                    "is 14 % larger in crazyflow)",
    "min_rotor_speed_rad_s": f"{_CFW}: thrust_min = 0.02136 N per motor (line 119): "
                             "sqrt(0.02136 / k_f) = 741.3 rad/s (the min thrust exact; "
                             "crazyflow's curve puts it at 7327 rpm = 767.2 rad/s)",
    "command_rate_hz": f"{_LSY}: [env] freq = 50, control_mode = 'state' (lines 46, 48): the "
                       "state setpoints come at 50 Hz",
    "attitude_rate_hz": f"{_LSY}: [sim] attitude_freq = 500, freq = 500 (lines 32-33): the "
                        "onboard (Mellinger) attitude loop and the physics at 500 Hz",
})

PRESET_SOURCES: MappingProxyType[str, MappingProxyType[str, str]] = MappingProxyType({
    "racer": MappingProxyType({
        "mass_kg": f"{_FG}: vehicle_mass",
        "inertia_kg_m2": f"{_FG}: vehicle_inertia_xx/yy/zz (zz 0.0069 as in the node defaults)",
        "arm_length_m": f"{_FG}: moment_arm (per-axis arm; rotors at (+-L, +-L))",
        "thrust_coefficient_n_s2": f"{_FG}: thrust_coefficient",
        "torque_coefficient_nm_s2": f"{_FG}: torque_coefficient",
        "motor_time_constant_s": f"{_FG}: motor_time_constant",
        "rotor_inertia_kg_m2": f"{_FG}: motor_rotational_inertia",
        "max_rotor_speed_rad_s": f"{_FG}: max_prop_speed (thrust-to-weight 3.77)",
        "drag_coefficient_kg_m": f"{_FG}: drag_coefficient (F = -c |v| v; 1.2 g at 11 m/s)",
        "aero_moment_coefficient_nm_s2": f"{_FG}: aeromoment_coefficient_xx/yy/zz",
        "max_tilt_rad": f"{_FG}: no tilt limit (pi): FlightGoggles' drone is a rigid body "
                        "with rotor thrusts and a body-rate controller, nothing in its "
                        "dynamics or its rate interface bounds the attitude, and racing quads "
                        "flip and fly inverted; what bounds it is thrust and body rates",
        "max_body_rates_rad_s": "design choice: 10 rad/s roll/pitch, 5 rad/s yaw; the torque "
                                "authority at hover (160 rad/s^2 roll/pitch) reaches 10 rad/s "
                                "in 0.06 s, about three motor time constants",
        "max_speed_mps": "derived from the thrust: level flight at 15.2 m/s needs 68% of the "
                         "max thrust (c v^2 = 23.1 N against the drag, m g = 9.8 N against "
                         "gravity: 25.1 of 37.0 N), leaving 32% for turning and attitude "
                         "control; the top speed with the whole thrust, c v^2 = "
                         "sqrt(T_max^2 - (m g)^2), is 18.9 m/s with no authority left. (The "
                         "same 15.2 m/s the former 67 deg tilt limit gave.)",
        "linear_drag_coefficient_kg_s": f"{_FG}: no linear drag term (0)",
        "min_rotor_speed_rad_s": f"{_FG}: rotor speeds clamped at 0",
        "command_rate_hz": f"{_FG}: not declared (0; FlightGoggles takes rate commands at the "
                           "client's rate)",
        "attitude_rate_hz": f"{_FG}: not declared (0)",
    }),
    "crazyflie": MappingProxyType({
        "mass_kg": f"{_FORSTER}: mass 0.027 kg",
        "inertia_kg_m2": f"{_FORSTER}: ixx=iyy=1.4e-5, izz=2.17e-5",
        "arm_length_m": f"{_FORSTER}: arm 0.0397 m centre-to-rotor, i.e. 0.0397/sqrt(2) = "
                        "0.0281 m per axis (cf2x.urdf rotors at (+-0.028, +-0.028))",
        "thrust_coefficient_n_s2": f"{_FORSTER}: kf 3.16e-10 N/rpm^2 = 2.88e-8 N/(rad/s)^2",
        "torque_coefficient_nm_s2": f"{_FORSTER}: km 7.94e-12 N m/rpm^2 = 7.24e-10 N m/(rad/s)^2",
        "motor_time_constant_s": "CrazyS rotors_description/urdf/crazyflie2.xacro (gsilano/CrazyS,"
                                 " Förster-based): time_constant_down 0.025 s (up: 0.0125 s); "
                                 "the slower one",
        "rotor_inertia_kg_m2": "CrazyS crazyflie2.xacro rotor cuboid (mass_rotor 0.5 g, "
                               "radius_rotor 22.5 mm x 7 mm): m (a^2 + b^2) / 12 = 2.3e-8",
        "max_rotor_speed_rad_s": f"{_FORSTER}: thrust2weight 2.25 -> sqrt(2.25 m g / (4 kf))",
        "drag_coefficient_kg_m": f"{_FORSTER}: only linear (rotor) drag identified (0)",
        "aero_moment_coefficient_nm_s2": f"{_FORSTER}: not identified (0)",
        "max_tilt_rad": "kept at 45 deg, a real limit of the vehicle as flown: "
                        "lsy_drone_racing's attitude interface sends roll/pitch in degrees "
                        "(cflib commander.send_setpoint) to the stock crazyflie-firmware, whose "
                        "attitude controller (attitude_pid_controller.c) is a PID per Euler "
                        "angle, singular at 90 deg pitch and increasingly cross-coupled before; "
                        "45 deg within that is a design choice (level flight at the limit needs "
                        "1.41 g, 63% of the 2.25 g max thrust)",
        "max_body_rates_rad_s": "design choice: 10 rad/s roll/pitch, 3.5 rad/s (200 deg/s) yaw;"
                                " the torque authority at hover (~530 rad/s^2 roll/pitch) "
                                "reaches 10 rad/s in 0.02 s",
        "max_speed_mps": "gym-pybullet-drones cf2x: MAX_SPEED_KMH = 30 (8.33 m/s)",
        "linear_drag_coefficient_kg_s": f"{_FORSTER}: drag_coeff_xy 9.1785e-7 kg/rad times the "
                                        "summed hover rotor speed (4 x 1516 rad/s) = 5.6e-3",
        "min_rotor_speed_rad_s": "rotor speeds clamped at 0 (as gym-pybullet-drones)",
        "command_rate_hz": "not declared (0): the classic Crazyflie has no fixed setpoint rate "
                           "here; the simulator's controller rate applies",
        "attitude_rate_hz": "not declared (0): the simulator's inner loops apply (the stock "
                            "firmware runs its attitude PID at 500 Hz)",
    }),
    "cpc": MappingProxyType({
        "mass_kg": f"{_CPC}: mass 0.85",
        "inertia_kg_m2": f"{_CPC}: inertia diag(0.001, 0.001, 0.0017)",
        "arm_length_m": f"{_CPC}: arm_length 0.15 m is centre to motor (diagonal), i.e. "
                        "0.15/sqrt(2) = 0.106 m per axis",
        "thrust_coefficient_n_s2": f"{_CPC}: TWR_max 3.3 -> 3.3 x 0.85 x 9.81 / 4 = 6.879 N per "
                                   "rotor = k_f w_max^2; k_f = 6.879 / 3000^2 = 7.64e-7 with "
                                   "the w_max chosen below",
        "torque_coefficient_nm_s2": f"{_CPC}: torque_coeff 0.05 (m, torque / thrust per rotor) "
                                    "x k_f = 3.82e-8",
        "motor_time_constant_s": "not in the yaml (its model commands thrusts directly); "
                                 f"{_FG}: motor_time_constant 0.02 s, a drone of the same class",
        "rotor_inertia_kg_m2": f"{_CPC}: the model has no rotor inertia (0; FlightGoggles' "
                               "6.62e-6 made this light airframe sag 0.47 m in the simulator)",
        "max_rotor_speed_rad_s": "design choice: 3000 rad/s (28,600 rpm, a 5-inch racing motor's "
                                 "range); only the product k_f w_max^2 is given, the choice "
                                 "only scales the motor-speed variables",
        "drag_coefficient_kg_m": f"{_CPC}: the model has no drag (0)",
        "aero_moment_coefficient_nm_s2": f"{_CPC}: the model has no aerodynamic moment (0)",
        "max_tilt_rad": f"{_CPC}: no tilt limit (pi): the yaml bounds thrust and body rates "
                        "only, and CPC's time-optimal Split-S flies inverted (tilt up to "
                        "170-178 deg) through the split",
        "max_body_rates_rad_s": f"{_CPC}: omega_max_xy 15, omega_max_z 0.3 rad/s",
        "max_speed_mps": "design choice: 30 m/s (the yaml has no speed limit; the paper's "
                         "time-optimal laps peak near 20 m/s)",
        "linear_drag_coefficient_kg_s": f"{_CPC}: no drag (0)",
        "min_rotor_speed_rad_s": f"{_CPC}: thrust_min 0 N per rotor",
        "command_rate_hz": f"{_CPC}: not declared (0; the papers fly an MPC at their own rate)",
        "attitude_rate_hz": f"{_CPC}: not declared (0)",
    }),
    "cf21B_500": _CF21B_500_SOURCES,
})
PRESET_SOURCES = MappingProxyType(dict(PRESET_SOURCES) | {"cf2x": PRESET_SOURCES["crazyflie"]})


def get_vehicle(name: str) -> Vehicle:
    """The preset called ``name``; unknown names raise InvalidVehicleError listing the known."""
    try:
        return PRESETS[name]
    except (KeyError, TypeError):
        raise InvalidVehicleError(
            f"unknown vehicle {name!r}; known vehicles: {', '.join(sorted(PRESETS))}") from None


def vehicle_from_dict(doc: object) -> Vehicle:
    """Build a Vehicle from a JSON-like mapping with exactly the field names as keys.

    Unknown and missing keys are refused by name; so are non-numeric (including boolean),
    non-finite and non-positive values (zero allowed where documented).
    """
    if not isinstance(doc, dict):
        raise InvalidVehicleError(f"a vehicle must be a JSON object, got {type(doc).__name__}")
    unknown = sorted(str(k) for k in doc if k not in _FIELD_NAMES)
    if unknown:
        raise InvalidVehicleError(f"unknown vehicle key(s): {', '.join(unknown)}")
    missing = [k for k in _FIELD_NAMES if k not in doc and k not in _OPTIONAL_FIELDS]
    if missing:
        raise InvalidVehicleError(f"missing vehicle key(s): {', '.join(missing)}")
    kwargs: dict[str, Any] = {}
    for key, value in doc.items():
        if key in _VECTOR_FIELDS:
            if not isinstance(value, list | tuple) or len(value) != 3:
                raise InvalidVehicleError(f"{key}: must be a list of 3 numbers, got {value!r}")
            value = tuple(value)
        kwargs[key] = value
    return Vehicle(**kwargs)


def vehicle_to_dict(vehicle: Vehicle) -> dict[str, Any]:
    """Plain JSON-friendly dict (tuples as lists); ``vehicle_from_dict`` inverts it."""
    out: dict[str, Any] = {}
    for name in _FIELD_NAMES:
        value = getattr(vehicle, name)
        out[name] = list(value) if isinstance(value, tuple) else value
    return out
