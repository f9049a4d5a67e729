"""The race line's margins from the vehicle and its interface, and their certification.

A race line planned to the limits themselves leaves the loops that follow it nothing: the
attitude and position loops need thrust to correct with, a drone whose thrust lags its
commands by ``response_lag_s`` (motor time constant + half the command period) misses
``jerk * lag`` of the planned acceleration, and it flies off the line by a tracking error
that grows with speed. :class:`RaceMargins` holds what the race line keeps back for that
(world z up, SI units):

- ``thrust_headroom_mps2`` ``h``: the planned collective thrust stays in ``[min + h, max - h]``;
- ``max_jerk_mps3``: ``|jerk| <= h / (LAG_UNCERTAINTY lag)`` (the acceleration a loop misses
  by the share of its lag it does not compensate stays within the headroom); the rotors'
  thrust-rate bound is kept besides;
- ``tilt_headroom_rad``: a declared tilt limit is planned to less this (the flight's
  corrections tilt beyond the plan), and the flight holds the limit itself;
- the tube ``tube0_m + tube_s * speed`` (m): every gate is crossed and the line reaches at
  least ``frame half-depth + tube(speed at the passage)`` past the gate's plane (along its +x)
  before it may turn back, and is that far before the plane when it starts its straight
  approach; it never passes through an opening backwards; and it keeps
  ``radius + margin + min(tube(speed), max_tube_m)`` from the bodies (frames, poles, boxes,
  the ground).

:func:`certify_margins` measures a finished line against them (:class:`MarginReport`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from trackdesigner.core.errors import InvalidOptionError
from trackdesigner.core.geometry.types import FloatArray
from trackdesigner.core.planning.clearance import ClearanceConfig
from trackdesigner.core.planning.trajectory import Trajectory
from trackdesigner.core.track.model import Track
from trackdesigner.core.vehicle.dynamics import THRUST_HEADROOM_FRACTION, TILT_SETPOINT_FRACTION
from trackdesigner.core.vehicle.params import GRAVITY_MPS2, VehicleLimits

TILT_CORRECTION_FRACTION = 0.05  # of a declared tilt limit, between the line's tilt and the
# inner loop's setpoint bound (TILT_SETPOINT_FRACTION of it): room for the position loop's
# corrections (planned up to the setpoint bound itself, the cf21B_500's IROS 2022 line held its
# setpoint at the bound for 0.4 s while the drone fell behind, and crashed braking)
TILT_HEADROOM_FRACTION = 1.0 - TILT_SETPOINT_FRACTION + TILT_CORRECTION_FRACTION
"""Of a declared tilt limit, kept for the loops: the line plans to at most (1 - this) of it
(0.8). The setpoint bound keeps ``1 - TILT_SETPOINT_FRACTION`` for the attitude loop's
overshoot, ``TILT_CORRECTION_FRACTION`` is the position loop's."""
HEADROOM_FRACTION = THRUST_HEADROOM_FRACTION  # of the thrust range kept at each end (0.1)
LAG_UNCERTAINTY = 0.5  # of response_lag_s the flight does not compensate: the controllers lead
# their acceleration command by the vehicle's lag (MPCConfig.lag_compensation), so the jerk
# bound covers only the share of the lag that is not known (a lead 25 % short already fails
# the lsy 2025/26 line in crazyflow at 100 m/s^3)
TUBE0_M = 0.02  # the tracking tube's radius at rest, m
TUBE_LAG_SCALE = 0.0  # tube_s = this * response_lag_s (s: metres per m/s of speed): 0, as
# with the lag compensated the tracking error no longer grows with speed (lsy 2025/26 in
# crazyflow: RMSE 0.1 m at full speed); at 0.5 the lsy 2025/26 line took 6.33 s, not 3.9 s
TUBE_ROOM_FRACTION = 0.5  # the bodies' tube is capped at this much of the narrowest
# opening's spare half-width (beyond the drone's clearance): the line must still fit through
CERTIFY_DT_S = 0.002  # the certification samples the line at this step


@dataclass(frozen=True)
class RaceMargins:
    """What the race line keeps back from the limits (see the module docstring).

    Attributes:
        thrust_headroom_mps2: Thrust kept at both ends of the collective range, m/s^2 (>= 0).
        max_jerk_mps3: Largest planned |jerk|, m/s^3 (inf: none).
        tube0_m: Tracking tube radius at rest, m (>= 0).
        tube_s: Its growth with speed, s (m per m/s; >= 0). Both 0: no tube.
        max_tube_m: The bodies' tube is capped here, m (inf: not capped).
        gate_depth: Plan the gate depths and the no-backward rule (needs 2+ pieces).
        response_lag_s: The lag the defaults came from, s (0: unknown; for the record).
        tilt_headroom_rad: A declared tilt limit is planned to at most the limit less this,
            rad (>= 0).
    """

    thrust_headroom_mps2: float = 0.0
    max_jerk_mps3: float = math.inf
    tube0_m: float = 0.0
    tube_s: float = 0.0
    max_tube_m: float = math.inf
    gate_depth: bool = True
    response_lag_s: float = 0.0
    tilt_headroom_rad: float = 0.0

    def __post_init__(self) -> None:
        for name in ("thrust_headroom_mps2", "max_jerk_mps3", "tube0_m", "tube_s", "max_tube_m",
                     "response_lag_s", "tilt_headroom_rad"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or math.isnan(v) or v < 0:
                raise InvalidOptionError(f"{name} must be a number >= 0, got {v!r}")
            object.__setattr__(self, name, float(v))
        if self.max_jerk_mps3 == 0.0:
            raise InvalidOptionError("max_jerk_mps3 must be positive (inf: no bound)")

    def tube_m(self, speed: FloatArray | float) -> FloatArray:
        """The tube's radius at ``speed`` (m/s), m."""
        return self.tube0_m + self.tube_s * np.asarray(speed, dtype=float)

    def depth_m(self, half_depth_m: float, speed: FloatArray | float) -> FloatArray:
        """How far past (before) a gate's plane the line must reach at ``speed``, m."""
        return half_depth_m + self.tube_m(speed)

    def planned_tilt_rad(self, max_tilt_rad: float, limit_margin: float) -> float:
        """The tilt a line is planned to under a declared limit ``max_tilt_rad`` (rad) at
        ``limit_margin``: the lower of the limit times the margin and the limit less the
        headroom, rad."""
        return min(max_tilt_rad * limit_margin, max_tilt_rad - self.tilt_headroom_rad)

    def as_record(self) -> dict[str, float | bool | None]:
        """The margins with units in their keys (JSON: inf as None)."""
        def fin(x: float) -> float | None:
            return None if math.isinf(x) else x
        return {"thrust_headroom_mps2": self.thrust_headroom_mps2,
                "max_jerk_mps3": fin(self.max_jerk_mps3), "tube0_m": self.tube0_m,
                "tube_s": self.tube_s, "max_tube_m": fin(self.max_tube_m),
                "gate_depth": self.gate_depth, "response_lag_s": self.response_lag_s,
                "tilt_headroom_deg": math.degrees(self.tilt_headroom_rad)}


def race_margins(limits: VehicleLimits, track: Track | None = None,
                 clearance: ClearanceConfig | None = None, *,
                 thrust_headroom_mps2: float | None = None, max_jerk_mps3: float | None = None,
                 tube0_m: float | None = None, tube_s: float | None = None,
                 gate_depth: bool = True, tilt_headroom_rad: float | None = None
                 ) -> RaceMargins:
    """The margins for ``limits`` (each given one kept, None: derived): the headroom
    ``HEADROOM_FRACTION`` of the thrust range; the jerk bound headroom / (``LAG_UNCERTAINTY``
    lag) (none without a known lag); ``TUBE0_M`` and ``TUBE_LAG_SCALE * lag``; the bodies'
    tube capped at ``TUBE_ROOM_FRACTION`` of the narrowest rectangle opening's spare
    half-width (with ``track`` and ``clearance``); ``TILT_HEADROOM_FRACTION`` of a declared
    tilt limit."""
    lag = limits.response_lag_s
    h = (HEADROOM_FRACTION * (limits.max_thrust_mps2 - limits.min_thrust_mps2)
         if thrust_headroom_mps2 is None else thrust_headroom_mps2)
    if max_jerk_mps3 is None:
        max_jerk_mps3 = h / (LAG_UNCERTAINTY * lag) if lag > 0 and h > 0 else math.inf
    cap = math.inf
    if track is not None and clearance is not None:
        spare = [min(g.width_m, g.height_m) / 2.0 - clearance.required_m
                 for g in track.gates if not g.is_sphere]
        if spare:
            cap = max(0.0, TUBE_ROOM_FRACTION * min(spare))
    if tilt_headroom_rad is None:
        tilt_headroom_rad = (TILT_HEADROOM_FRACTION * limits.max_tilt_rad
                             if limits.tilt_limited else 0.0)
    return RaceMargins(h, max_jerk_mps3, TUBE0_M if tube0_m is None else tube0_m,
                       TUBE_LAG_SCALE * lag if tube_s is None else tube_s, cap, gate_depth, lag,
                       tilt_headroom_rad)


@dataclass(frozen=True)
class MarginReport:
    """A line measured against its margins (world frame, SI units, radians).

    Attributes:
        depth_after_m: Per passage, how far past the gate's plane (along +x) the line goes
            before it first turns back (v . x < 0) or the next passage or its end; NaN for a
            sphere waypoint and after a last passage the line ends at. ``depth_before_m`` likewise
            before the plane, backwards in time.
        required_m: Per passage, frame half-depth + tube(speed at the passage).
        backward_passes: Crossings of any gate's opening against its +x.
        max_tilt_rad, max_jerk_mps3, max_thrust_mps2, min_thrust_mps2: Along the line.
    """

    depth_after_m: tuple[float, ...]
    depth_before_m: tuple[float, ...]
    required_m: tuple[float, ...]
    backward_passes: int
    max_tilt_rad: float
    max_jerk_mps3: float
    max_thrust_mps2: float
    min_thrust_mps2: float

    @property
    def min_gate_depth_m(self) -> float:
        """The shallowest depth past or before a rectangle gate, m (inf: none)."""
        d = [x for x in self.depth_after_m + self.depth_before_m if not math.isnan(x)]
        return min(d) if d else math.inf

    @property
    def short_gates(self) -> int:
        """Passages whose depth (after or before) is below the required one (1 mm slack)."""
        return sum(1 for a, b, r in zip(self.depth_after_m, self.depth_before_m,
                                        self.required_m, strict=True)
                   if not math.isnan(r) and _nanmin(a, b) < r - 1e-3)


def certify_margins(traj: Trajectory, track: Track, limits: VehicleLimits,
                    clearance: ClearanceConfig, dt_s: float = CERTIFY_DT_S,
                    margins: RaceMargins | None = None) -> MarginReport:
    """Measure ``traj`` (its passages ``track.passages`` at ``traj.gate_times_s``) against
    the margins (``margins``: the tube for the required depths; None: no tube)."""
    margins = margins or RaceMargins()
    n = max(2, math.ceil(traj.duration_s / dt_s) + 1)
    t = np.linspace(0.0, traj.duration_s, n)
    X = traj.evaluate_up_to(t, 3)
    p, v, a, j = X[0], X[1], X[2], X[3]
    sp = np.linalg.norm(v, axis=1)
    f = a + np.array([0.0, 0.0, GRAVITY_MPS2]) + (limits.quadratic_drag_per_m * sp
                                                    + limits.linear_drag_per_s)[:, None] * v
    fn = np.linalg.norm(f, axis=1)
    tilt = np.arccos(np.clip(f[:, 2] / np.maximum(fn, 1e-12), -1.0, 1.0))
    half = clearance.frame_depth_m / 2.0
    gate_t = np.asarray(traj.gate_times_s, dtype=float)
    after, before, req = [], [], []
    for k, gi in enumerate(track.passages):
        g = track.gates[gi]
        if g.is_sphere or k >= gate_t.size:
            after.append(math.nan)
            before.append(math.nan)
            req.append(math.nan)
            continue
        nrm, c = g.axis, np.array(g.position)
        i0 = int(np.clip(np.searchsorted(t, gate_t[k]), 0, n - 1))
        x = (p - c) @ nrm
        vx = v @ nrm
        hi = int(np.searchsorted(t, gate_t[k + 1])) if k + 1 < gate_t.size else n
        lo = int(np.searchsorted(t, gate_t[k - 1])) if k > 0 else 0
        turn = np.flatnonzero(vx[i0:hi] < 0.0)
        end = i0 + int(turn[0]) if turn.size else hi - 1
        # (none where the line ends at the passage: nothing after it to turn)
        after.append(float(x[max(i0, end)]) if gate_t[k] < traj.duration_s - 1e-9
                     else math.nan)
        turn_b = np.flatnonzero(vx[lo:i0 + 1][::-1] < 0.0)
        start = i0 - int(turn_b[0]) if turn_b.size else lo
        before.append(float(-x[min(i0, start)]))
        req.append(float(margins.depth_m(half, sp[i0])))
    backward = 0
    for g in track.gates:
        if g.is_sphere:
            continue
        R, c = g.rotation, np.array(g.position)
        loc = (p - c) @ R  # gate coordinates (n, 3)
        cross = np.flatnonzero((loc[:-1, 0] > 0.0) & (loc[1:, 0] <= 0.0))
        for i in cross:
            w = loc[i, 0] / (loc[i, 0] - loc[i + 1, 0])
            q = loc[i] + w * (loc[i + 1] - loc[i])
            if abs(q[1]) <= g.width_m / 2.0 and abs(q[2]) <= g.height_m / 2.0:
                backward += 1
    return MarginReport(tuple(after), tuple(before), tuple(req), backward,
                        float(tilt.max()), float(np.linalg.norm(j, axis=1).max()),
                        float(fn.max()), float(fn.min()))


def margins_record(margins: RaceMargins | None, report: MarginReport | None
                   ) -> dict[str, object]:
    """The race record's ``"margins"`` object: every margin used and what the line reached."""
    out: dict[str, object] = dict(margins.as_record()) if margins is not None else {}
    if report is not None:
        def fin(x: float) -> float | None:
            return None if math.isnan(x) or math.isinf(x) else x
        out.update({
            "gate_depth_m": [fin(_nanmin(a, b)) for a, b in zip(report.depth_after_m,
                                                            report.depth_before_m, strict=True)],
            "gate_depth_after_m": [fin(x) for x in report.depth_after_m],
            "gate_depth_before_m": [fin(x) for x in report.depth_before_m],
            "required_gate_depth_m": [fin(x) for x in report.required_m],
            "min_gate_depth_m": fin(report.min_gate_depth_m),
            "short_gates": report.short_gates,
            "backward_passes": report.backward_passes,
            "max_tilt_rad": report.max_tilt_rad, "max_jerk_mps3_reached": report.max_jerk_mps3,
            "max_thrust_mps2_reached": report.max_thrust_mps2,
            "min_thrust_mps2_reached": report.min_thrust_mps2})
    return out


def _nanmin(a: float, b: float) -> float:
    """The smaller of a and b, ignoring a NaN (NaN if both are)."""
    if math.isnan(a):
        return b
    return a if math.isnan(b) else min(a, b)
