"""Dynamic feasibility of a trajectory against a vehicle's limits (differential flatness).

With world z up and gravity ``-g e_z``, the rotors must supply the mass-normalised force

    f = a + g e_z + (k_q |v| + k_l) v        (m/s^2; the drag terms are 0 unless the limits
                                              carry the vehicle's drag coefficients)

so the collective thrust is ``c = |f|``, the body z axis is ``z_b = f / c`` and the tilt is the
angle between ``z_b`` and world z. Following Mellinger & Kumar (2011), the angular velocity
perpendicular to ``z_b`` has magnitude ``|f' - (z_b . f') z_b| / c`` (``f' = j`` without drag),
and the rate about ``z_b`` is ``psi_rate * z_b[2]`` from the yaw reference. Limits without a
tilt limit (``max_tilt_rad`` = pi, ``VehicleLimits.tilt_limited`` False) never give a tilt
violation: such a vehicle may fly at any attitude, inverted included.

Sampling: every ``dt_s`` over the whole flight, plus both ends of every segment (left and right
limits at each boundary), plus every interior stationary point of the speed (real roots of
``v . a`` per segment), so the maximum speed is exact and the other maxima are accurate to
O(dt^2) of their curvature.

Geometry: given a ``track``, :func:`check_feasibility` also checks that the drone sphere keeps
clear of the ground, the arena, every gate's frame and every obstacle in continuous time
(``core/planning/clearance.py``); those violations join the report, and ``feasible`` then means
flyable *and* within the limits.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from enum import Enum
from typing import TYPE_CHECKING, Any

import numpy as np

from trackdesigner.core.errors import InvalidOptionError
from trackdesigner.core.geometry.types import FloatArray
from trackdesigner.core.planning.trajectory import Trajectory, falling_factorials
from trackdesigner.core.vehicle.params import GRAVITY_MPS2, VehicleLimits

if TYPE_CHECKING:
    from trackdesigner.core.planning.clearance import ClearanceConfig
    from trackdesigner.core.track.model import Track

_REL_TOL = 1e-9  # a value counts as breaking a limit when beyond it by more than this, relatively
_MAX_SAMPLES = 5_000_000
_MIN_SPEED_SCALE = 1e-3  # stretch search range: up to 1000x slower
_BISECT_STEPS = 24  # lambda to 1e-5 relative over [1, 1000]


class ViolationKind(Enum):
    """Which limit a violation breaks: a vehicle limit, or (with a track) a clearance."""

    THRUST = "thrust"
    TILT = "tilt"
    BODY_RATE = "body_rate"
    YAW_RATE = "yaw_rate"
    SPEED = "speed"
    GROUND = "ground"
    ARENA = "arena"
    GATE_FRAME = "gate_frame"
    OBSTACLE = "obstacle"

    @property
    def is_geometric(self) -> bool:
        """A clearance (ground, arena, gate frame, obstacle) rather than a vehicle limit."""
        return self in GEOMETRIC_KINDS


GEOMETRIC_KINDS = frozenset({ViolationKind.GROUND, ViolationKind.ARENA, ViolationKind.GATE_FRAME,
                             ViolationKind.OBSTACLE})

UNITS: dict[ViolationKind, str] = {
    ViolationKind.THRUST: "m/s^2", ViolationKind.TILT: "rad", ViolationKind.BODY_RATE: "rad/s",
    ViolationKind.YAW_RATE: "rad/s", ViolationKind.SPEED: "m/s", ViolationKind.GROUND: "m",
    ViolationKind.ARENA: "m", ViolationKind.GATE_FRAME: "m", ViolationKind.OBSTACLE: "m"}


@dataclass(frozen=True)
class Violation:
    """One contiguous time interval where a limit is broken.

    Attributes:
        kind: The limit broken.
        t_start_s, t_end_s: First and last sample time beyond the limit, seconds (for a
            clearance: the contact's start and end, refined by bisection).
        segment: Segment index of the worst sample.
        worst_value: Worst value in the interval (the minimum for a minimum-thrust breach;
            for a clearance the smallest distance of the drone's centre from the body, m).
        limit: The limit it breaks (max, or min thrust; for a clearance the distance required,
            drone radius + margin), in ``units``.
        units: Units of ``worst_value`` and ``limit``.
        gate, name: For a gate frame: the gate's index in ``track.gates`` and its name (or
            ``"gate i"`` when it has none).
        obstacle, obstacle_kind: For an obstacle: its index in ``track.obstacles`` and
            ``"pole"`` or ``"box"``.
    """

    kind: ViolationKind
    t_start_s: float
    t_end_s: float
    segment: int
    worst_value: float
    limit: float
    units: str
    gate: int | None = None
    name: str | None = None
    obstacle: int | None = None
    obstacle_kind: str | None = None

    @property
    def depth_m(self) -> float:
        """For a clearance: how far the drone came inside the required distance (m, > 0)."""
        return self.limit - self.worst_value

    def describe(self) -> str:
        """One line for people, e.g. ``clips the frame of G4 by 0.12 m in segment 3 (t
        8.30 s)``."""
        t0, t1 = f"{self.t_start_s:.2f}", f"{self.t_end_s:.2f}"
        when = f"t {t0} s" if t0 == t1 else f"t {t0}-{t1} s"
        where = f"in segment {self.segment} ({when})"
        kind, w = self.kind, self.worst_value
        if kind is ViolationKind.GROUND:
            what = (f"dips {_metres(-w)} below the ground" if w < 0 else
                    f"flies too low: {_metres(w)} above the ground, needs {_metres(self.limit)}")
        elif kind is ViolationKind.ARENA:
            what = (f"leaves the arena by {_metres(-w)}" if w < 0 else
                    f"comes within {_metres(w)} of the arena's boundary, needs "
                    f"{_metres(self.limit)}")
        elif kind is ViolationKind.GATE_FRAME:
            what = f"clips the frame of {self.name} by {_metres(self.depth_m)}"
        elif kind is ViolationKind.OBSTACLE:
            j = self.obstacle if self.obstacle is not None else -1
            what = (f"hits {self.obstacle_kind} {j + 1} (obstacles[{j}]) "
                    f"by {_metres(self.depth_m)}")
        else:
            label = kind.value.replace("_", " ")
            if kind is ViolationKind.THRUST and w < self.limit:
                what = f"thrust {w:.3g} {self.units} below the minimum {self.limit:.3g}"
            else:
                what = f"{label} {w:.3g} {self.units} over the limit {self.limit:.3g}"
        return f"{what} {where}"

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-friendly values (a clearance adds ``depth_m`` and, for a gate frame,
        ``gate`` and ``name``, for an obstacle ``obstacle`` and ``obstacle_kind``)."""
        out: dict[str, Any] = {
            "kind": self.kind.value, "t_start_s": self.t_start_s, "t_end_s": self.t_end_s,
            "segment": self.segment, "worst": self.worst_value, "limit": self.limit,
            "units": self.units}
        if self.kind.is_geometric:
            out["depth_m"] = self.depth_m
            for key in ("gate", "name", "obstacle", "obstacle_kind"):
                if getattr(self, key) is not None:
                    out[key] = getattr(self, key)
            out["description"] = self.describe()
        return out


def _metres(x: float) -> str:
    """A length for people: centimetres and up in metres, smaller in millimetres."""
    return f"{x:.2f} m" if abs(x) >= 0.005 else f"{x * 1e3:.1f} mm"


@dataclass(frozen=True)
class FeasibilityReport:
    """Result of :func:`check_feasibility`.

    Attributes:
        feasible: True when no limit is broken anywhere (and, when a track was given, the
            drone keeps clear of everything: flyable).
        violations: Every broken interval, sorted by start time.
        max_thrust_mps2, min_thrust_mps2: Extremes of the collective thrust ``|f|``, m/s^2.
        max_tilt_rad: Largest tilt of the thrust axis from world z, rad.
        max_body_rate_rad_s: Largest roll/pitch rate magnitude, rad/s.
        max_yaw_rate_rad_s: Largest |rate about body z|, rad/s.
        max_speed_mps: Largest speed, m/s.
        limits: The limits checked against.
        required_stretch: Per kind, the duration scale factor at which every violating sample
            of this trajectory, uniformly slowed down, meets the limit (1.0 if none violate).
        n_samples: How many time points were checked.
        flyable: None when no track was given; else True when no clearance is broken.
    """

    feasible: bool
    violations: tuple[Violation, ...]
    max_thrust_mps2: float
    min_thrust_mps2: float
    max_tilt_rad: float
    max_body_rate_rad_s: float
    max_yaw_rate_rad_s: float
    max_speed_mps: float
    limits: VehicleLimits
    required_stretch: tuple[tuple[ViolationKind, float], ...]
    n_samples: int
    flyable: bool | None = None

    @property
    def within_limits(self) -> bool:
        """True when no vehicle limit is broken (clearances aside)."""
        return not any(not v.kind.is_geometric for v in self.violations)

    @property
    def ratios(self) -> dict[ViolationKind, float]:
        """Worst value over its limit per kind (> 1 means broken); for thrust the worse of
        ``max / max_limit`` and ``min_limit / min``; for the tilt 0 without a tilt limit."""
        lim = self.limits
        thrust = self.max_thrust_mps2 / lim.max_thrust_mps2
        if lim.min_thrust_mps2 > 0:
            low = (lim.min_thrust_mps2 / self.min_thrust_mps2 if self.min_thrust_mps2 > 0
                   else math.inf)
            thrust = max(thrust, low)
        return {
            ViolationKind.THRUST: thrust,
            ViolationKind.TILT: (self.max_tilt_rad / lim.max_tilt_rad if lim.tilt_limited
                                 else 0.0),
            ViolationKind.BODY_RATE: self.max_body_rate_rad_s / lim.max_body_rate_rad_s,
            ViolationKind.YAW_RATE: self.max_yaw_rate_rad_s / lim.max_yaw_rate_rad_s,
            ViolationKind.SPEED: self.max_speed_mps / lim.max_speed_mps,
        }

    @property
    def max_ratio(self) -> float:
        """Largest worst-value / limit ratio over all kinds (> 1 means infeasible)."""
        return max(self.ratios.values())

    def violations_of(self, kind: ViolationKind) -> tuple[Violation, ...]:
        """The violations of one kind."""
        return tuple(v for v in self.violations if v.kind is kind)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-friendly values (non-finite numbers become None)."""
        def num(x: float) -> float | None:
            return x if math.isfinite(x) else None
        return {
            "feasible": self.feasible,
            "violations": [v.to_dict() for v in self.violations],
            "max_thrust_mps2": self.max_thrust_mps2,
            "min_thrust_mps2": self.min_thrust_mps2,
            "max_tilt_rad": self.max_tilt_rad,
            "max_body_rate_rad_s": self.max_body_rate_rad_s,
            "max_yaw_rate_rad_s": self.max_yaw_rate_rad_s,
            "max_speed_mps": self.max_speed_mps,
            "max_ratio": num(self.max_ratio),
            "ratios": {k.value: num(r) for k, r in self.ratios.items()},
            "stretch_factor": num(stretch_factor_estimate(self)),
            "limits": asdict(self.limits),
            "n_samples": self.n_samples,
            "within_limits": self.within_limits,
            "flyable": self.flyable,
        }


def stretch_factor_estimate(report: FeasibilityReport, *, margin: float = 1.02) -> float:
    """Suggested factor lambda >= 1 to multiply every segment duration by.

    Uniformly scaling time by lambda scales velocity by 1/lambda, acceleration by 1/lambda^2
    and jerk by 1/lambda^3; gravity does not scale, so the thrust, tilt and body-rate limits are
    solved for exactly per violating sample (see ``FeasibilityReport.required_stretch``) rather
    than from a power of the ratio. Returns 1.0 for a report within the limits (clearance
    violations are not mended by slowing down), else the largest required factor times
    ``margin``. Re-time, re-solve and re-check in a loop: a re-solved trajectory is only
    approximately the scaled one.
    """
    if report.within_limits:
        return 1.0
    needed = max((lam for _, lam in report.required_stretch), default=1.0)
    return max(1.0, needed) * margin


@dataclass(frozen=True)
class _Flat:
    """Per-sample flat outputs, arranged so that slowing down by 1/s is cheap to evaluate:
    ``f(s) = s^2 acc + s lin + g e_z`` and ``f'(s) = s^3 jerk + s^2 lin_dot``."""

    acc: FloatArray  # (M, 3): a + k_q |v| v
    lin: FloatArray  # (M, 3): k_l v
    jerk: FloatArray  # (M, 3): j + k_q (|v| a + (v.a / |v|) v)
    lin_dot: FloatArray  # (M, 3): k_l a
    speed: FloatArray  # (M,)
    psi_rate: FloatArray  # (M,)

    def take(self, idx: np.ndarray) -> _Flat:
        return _Flat(self.acc[idx], self.lin[idx], self.jerk[idx], self.lin_dot[idx],
                     self.speed[idx], self.psi_rate[idx])

    def quantities(self, s: FloatArray | float = 1.0,
                   kind: ViolationKind | None = None) -> dict[ViolationKind, FloatArray]:
        """Thrust, tilt, body rate, yaw rate and speed per sample when slowed down by 1/s
        (only ``kind`` if given)."""
        s = np.broadcast_to(np.asarray(s, dtype=float), self.speed.shape)
        if kind is ViolationKind.SPEED:
            return {kind: s * self.speed}
        s1 = s[:, None]
        f = s1 * s1 * self.acc + s1 * self.lin
        f[:, 2] += GRAVITY_MPS2
        thrust = np.sqrt(np.einsum("ma,ma->m", f, f))
        out: dict[ViolationKind, FloatArray] = {ViolationKind.THRUST: thrust}
        if kind in (None, ViolationKind.TILT):
            out[ViolationKind.TILT] = np.arctan2(np.hypot(f[:, 0], f[:, 1]), f[:, 2])
        safe = np.maximum(thrust, 1e-12)
        if kind in (None, ViolationKind.YAW_RATE):
            out[ViolationKind.YAW_RATE] = np.abs(s * self.psi_rate * f[:, 2] / safe)
        if kind in (None, ViolationKind.BODY_RATE):
            fdot = s1**3 * self.jerk + s1 * s1 * self.lin_dot
            along = np.einsum("ma,ma->m", f, fdot) / (safe * safe)
            perp = fdot - along[:, None] * f
            out[ViolationKind.BODY_RATE] = np.sqrt(np.einsum("ma,ma->m", perp, perp)) / safe
        if kind is None:
            out[ViolationKind.SPEED] = s * self.speed
        return out


def check_feasibility(traj: Trajectory, limits: VehicleLimits, *, dt_s: float = 0.01,
                      track: Track | None = None,
                      clearance: ClearanceConfig | None = None) -> FeasibilityReport:
    """Check ``traj`` against ``limits`` everywhere (see the module docstring for the model).

    Args:
        traj: The trajectory (world frame, z up).
        limits: Vehicle limits, e.g. ``get_vehicle("racer").limits``.
        dt_s: Dense sampling step, seconds (segment ends and speed extrema are added).
        track: The track flown; given, the drone's clearance from the ground, the arena, the
            gate frames and the obstacles is checked too (``check_clearance``).
        clearance: The clearance check's geometry (default ``ClearanceConfig()``); only with
            ``track``.
    """
    if clearance is not None and track is None:
        raise InvalidOptionError("a clearance configuration needs the track (track=...)")
    if isinstance(dt_s, bool) or not (isinstance(dt_s, int | float) and math.isfinite(dt_s)
                                      and dt_s > 0):
        raise InvalidOptionError(f"dt_s must be a positive finite number, got {dt_s!r}")
    n_dense = max(2, math.ceil(traj.duration_s / dt_s) + 1)
    if n_dense > _MAX_SAMPLES:
        raise InvalidOptionError(
            f"dt_s={dt_s} gives {n_dense} samples over {traj.duration_s:.3f} s "
            f"(max {_MAX_SAMPLES})")

    seg, tau = _sample_points(traj, n_dense)
    t = traj.segment_start_times_s[seg] + tau
    order = np.lexsort((tau, seg, t))  # time order; the left limit before the right at a boundary
    seg, tau, t = seg[order], tau[order], t[order]
    flat = _flat_outputs(traj, seg, tau, limits)
    values = flat.quantities()

    bounds = {  # (lower, upper) per kind; a lower bound of 0 is never checked
        ViolationKind.THRUST: (limits.min_thrust_mps2, limits.max_thrust_mps2),
        ViolationKind.TILT: (0.0, limits.max_tilt_rad if limits.tilt_limited else math.inf),
        ViolationKind.BODY_RATE: (0.0, limits.max_body_rate_rad_s),
        ViolationKind.YAW_RATE: (0.0, limits.max_yaw_rate_rad_s),
        ViolationKind.SPEED: (0.0, limits.max_speed_mps),
    }
    violations: list[Violation] = []
    stretch: list[tuple[ViolationKind, float]] = []
    for kind, (low, high) in bounds.items():
        val = values[kind]
        too_high = val > high * (1 + _REL_TOL)
        too_low = val < low * (1 - _REL_TOL) if low > 0 else np.zeros_like(too_high)
        of = traj.segment_of_piece[seg]  # reported by segment (a segment may have pieces)
        violations += _intervals(kind, too_high, val, high, t, of, worst_is_max=True)
        violations += _intervals(kind, too_low, val, low, t, of, worst_is_max=False)
        bad = np.flatnonzero(too_high | too_low)
        stretch.append((kind, _required_stretch(flat.take(bad), kind, low, high)))
    flyable: bool | None = None
    if track is not None:
        from trackdesigner.core.planning.clearance import check_clearance  # imports this module

        contacts = check_clearance(track, traj, clearance)
        flyable = not contacts
        violations += contacts
    violations.sort(key=lambda v: (v.t_start_s, v.kind.value))

    thrust = values[ViolationKind.THRUST]
    return FeasibilityReport(
        feasible=not violations,
        violations=tuple(violations),
        max_thrust_mps2=float(thrust.max()),
        min_thrust_mps2=float(thrust.min()),
        max_tilt_rad=float(values[ViolationKind.TILT].max()),
        max_body_rate_rad_s=float(values[ViolationKind.BODY_RATE].max()),
        max_yaw_rate_rad_s=float(values[ViolationKind.YAW_RATE].max()),
        max_speed_mps=float(values[ViolationKind.SPEED].max()),
        limits=limits,
        required_stretch=tuple(stretch),
        n_samples=int(t.size),
        flyable=flyable,
    )


def _sample_points(traj: Trajectory, n_dense: int) -> tuple[np.ndarray, FloatArray]:
    """Segment index and local time of the dense grid, every segment end, and speed extrema."""
    starts, durations = traj.segment_start_times_s, traj.durations_s
    n_seg = traj.n_segments
    t = np.linspace(0.0, traj.duration_s, n_dense)
    seg_d = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, n_seg - 1)
    seg_r, tau_r = _speed_stationary_points(traj)
    seg = np.concatenate([seg_d, np.repeat(np.arange(n_seg), 2), seg_r])
    tau = np.concatenate([t - starts[seg_d], np.stack([0 * durations, durations], 1).ravel(),
                          tau_r])
    return seg, np.clip(tau, 0.0, durations[seg])


def _speed_stationary_points(traj: Trajectory) -> tuple[np.ndarray, FloatArray]:
    """Real roots of d|v|^2/dt = 2 v.a inside each segment.

    Segments are grouped by the effective degree of ``v.a`` and each group's roots come from
    one batched eigenvalue call on the companion matrices (a loop over degrees, not samples).
    """
    n = traj.degree + 1
    empty = (np.zeros(0, dtype=int), np.zeros(0))
    if n < 3:
        return empty
    vel = traj.coefficients[..., 1:] * np.arange(1, n)  # (S, 3, n-1), ascending powers
    acc = vel[..., 1:] * np.arange(1, n - 1)  # (S, 3, n-2)
    outer = np.einsum("sai,saj->sij", vel, acc)
    prod = np.zeros((traj.n_segments, 2 * n - 4))
    for i in range(n - 1):  # polynomial product, looping over the degree only
        prod[:, i:i + n - 2] += outer[:, i, :]
    scale = np.abs(prod).max(axis=1, keepdims=True)
    significant = np.abs(prod) > 1e-13 * scale
    degree = np.where(significant.any(axis=1),
                      prod.shape[1] - 1 - np.argmax(significant[:, ::-1], axis=1), 0)
    segs: list[np.ndarray] = []
    taus: list[FloatArray] = []
    for deg in np.unique(degree[degree > 0]):
        group = np.flatnonzero(degree == deg)
        monic = prod[group, :deg] / prod[group, deg][:, None]
        companion = np.zeros((group.size, deg, deg))
        companion[:, 1:, :-1] = np.eye(deg - 1)
        companion[:, :, -1] = -monic
        roots = np.linalg.eigvals(companion)
        real = np.abs(roots.imag) <= 1e-7 * np.maximum(1.0, np.abs(roots.real))
        inside = real & (roots.real > 0.0) & (roots.real < traj.durations_s[group][:, None])
        rows, cols = np.nonzero(inside)
        segs.append(group[rows])
        taus.append(roots.real[rows, cols].astype(np.float64, copy=False))  # float64 for the stubs
    if not segs:
        return empty
    return np.concatenate(segs), np.concatenate(taus)


def _derivatives(traj: Trajectory, seg: np.ndarray,
                 tau: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Velocity, acceleration, jerk (each (M, 3)) and yaw rate (M,) at (segment, local time)."""
    n = traj.degree + 1
    stacked = np.zeros((traj.n_segments, 10, n))  # rows: v xyz, a xyz, j xyz, yaw rate
    for k in (1, 2, 3):
        if k < n:
            ff = falling_factorials(n - 1, k)[k:]
            stacked[:, 3 * k - 3:3 * k, : n - k] = traj.coefficients[..., k:] * ff
    if n > 1:
        stacked[:, 9, : n - 1] = traj.yaw_coefficients[:, 1:] * np.arange(1, n)
    powers = tau[:, None] ** np.arange(n)
    values = np.einsum("mrj,mj->mr", stacked[seg], powers)
    return values[:, 0:3], values[:, 3:6], values[:, 6:9], values[:, 9]


def _flat_outputs(traj: Trajectory, seg: np.ndarray, tau: FloatArray,
                  limits: VehicleLimits) -> _Flat:
    vel, acc, jerk, psi_rate = _derivatives(traj, seg, tau)
    speed = np.sqrt(np.einsum("ma,ma->m", vel, vel))
    kq, kl = limits.quadratic_drag_per_m, limits.linear_drag_per_s
    acc_eff, jerk_eff = acc, jerk
    if kq > 0:
        v_dot_a = np.einsum("ma,ma->m", vel, acc)
        along = np.divide(v_dot_a, speed, out=np.zeros_like(speed), where=speed > 0)
        acc_eff = acc + kq * speed[:, None] * vel
        jerk_eff = jerk + kq * (speed[:, None] * acc + along[:, None] * vel)
    return _Flat(acc_eff, kl * vel, jerk_eff, kl * acc, speed, psi_rate)


def _intervals(kind: ViolationKind, mask: np.ndarray, values: FloatArray, limit: float,
               t: FloatArray, seg: np.ndarray, *, worst_is_max: bool) -> list[Violation]:
    """One Violation per run of consecutive flagged samples (loops over runs, not samples)."""
    if not mask.any():
        return []
    edges = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    firsts = np.flatnonzero(edges == 1)
    lasts = np.flatnonzero(edges == -1) - 1
    out = []
    for first, last in zip(firsts, lasts, strict=True):
        chunk = values[first:last + 1]
        worst = first + int(np.argmax(chunk) if worst_is_max else np.argmin(chunk))
        out.append(Violation(kind=kind, t_start_s=float(t[first]), t_end_s=float(t[last]),
                             segment=int(seg[worst]), worst_value=float(values[worst]),
                             limit=float(limit), units=UNITS[kind]))
    return out


def _required_stretch(flat: _Flat, kind: ViolationKind, low: float, high: float) -> float:
    """Smallest uniform slow-down factor that brings every given sample within [low, high].

    Exact in closed form for speed (scales as 1/lambda) and, without linear drag, for the
    maximum thrust and the tilt (quadratic / linear in 1/lambda^2). Otherwise each sample is
    bisected on a log scale of lambda in [1, 1000], assuming its feasible set is an interval in
    lambda (true for thrust and tilt; body and yaw rates shrink as lambda grows in practice).
    """
    if flat.speed.size == 0:
        return 1.0
    if kind is ViolationKind.SPEED:
        return float(max(1.0, flat.speed.max() / high))
    no_linear = not np.any(flat.lin)
    if no_linear and kind is ViolationKind.TILT and high < 0.5 * math.pi:
        # tan(tilt) = u |a_h| / (g + u a_z) with u = 1/lambda^2
        denom = np.hypot(flat.acc[:, 0], flat.acc[:, 1]) - math.tan(high) * flat.acc[:, 2]
        u_max = _safe_ratio(math.tan(high) * GRAVITY_MPS2, denom)
        return _from_u(u_max)
    if no_linear and kind is ViolationKind.THRUST and low == 0.0:
        # |u a + g e_z|^2 = high^2  ->  |a|^2 u^2 + 2 g a_z u + g^2 - high^2 = 0
        a2 = np.einsum("ma,ma->m", flat.acc, flat.acc)
        ga = GRAVITY_MPS2 * flat.acc[:, 2]
        root = np.sqrt(ga * ga + a2 * (high * high - GRAVITY_MPS2**2))
        return _from_u(_safe_ratio(root - ga, a2))

    def ok(s: FloatArray) -> np.ndarray:
        val = flat.quantities(s, kind)[kind]
        res = val <= high * (1 + _REL_TOL)
        if low > 0:
            res &= val >= low * (1 - _REL_TOL)
        return res

    lo = np.full(flat.speed.shape, _MIN_SPEED_SCALE)  # feasible (else give up at 1000x)
    if not ok(lo).all():
        return 1.0 / _MIN_SPEED_SCALE
    hi = np.ones_like(lo)  # infeasible by construction
    for _ in range(_BISECT_STEPS):
        mid = np.sqrt(lo * hi)
        good = ok(mid)
        lo, hi = np.where(good, mid, lo), np.where(good, hi, mid)
    return float(1.0 / lo.min())


def _safe_ratio(num: FloatArray | float, den: FloatArray) -> FloatArray:
    """num / den where den > 0, +inf elsewhere (no constraint)."""
    return np.divide(num, den, out=np.full(den.shape, np.inf), where=den > 0)


def _from_u(u_max: FloatArray) -> float:
    """Stretch factor from the largest allowed u = 1/lambda^2 per sample."""
    u = float(np.min(u_max))
    return 1.0 if u >= 1.0 else min(1.0 / math.sqrt(max(u, 0.0)), 1.0 / _MIN_SPEED_SCALE)
