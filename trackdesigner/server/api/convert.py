"""Schemas <-> core, in one place: request models to tracks and planner inputs, core results to
response documents. No HTTP here beyond raising ``RequestValidationError`` for input that is
wrong only in the API's context (its ``loc`` names the field)."""

from __future__ import annotations

import logging
import time
from typing import Any

import numpy as np
from fastapi.exceptions import RequestValidationError

from trackdesigner.app.flight import checked, clearance_for
from trackdesigner.app.summary import plan_summary, track_warnings
from trackdesigner.core.errors import PlanningError, TrackDesignerError
from trackdesigner.core.planning.minsnap import MAX_DURATION_S, MIN_DURATION_S, PlannerOptions
from trackdesigner.core.planning.pipeline import PlanResult, TimingSpec, plan_trajectory
from trackdesigner.core.planning.trajectory import ACCELERATION, DERIVATIVE_NAMES
from trackdesigner.core.planning.yaw import resolve_yaw
from trackdesigner.core.track.model import Track, with_effective_start
from trackdesigner.core.vehicle.params import Vehicle, get_vehicle
from trackdesigner.io.formats import finite_json
from trackdesigner.io.formats.track_json import track_from_dict, track_to_dict
from trackdesigner.io.formats.trajectory_json import trajectory_to_dict
from trackdesigner.io.reader import (
    MAX_UPLOAD_BYTES,
    TrackFileError,
    decode_text,
    read_track_text,
)
from trackdesigner.server.api.schemas import TrackIn, TrajectoryRequest

MAX_PLAN_PASSAGES = 10_000  # gates x laps the API plans in one request
MAX_OPTIMIZE_PASSAGES = 1_000  # the time optimiser's Newton steps are dense: O(passages^3)
MAX_RACE_PASSAGES = 100  # the race line: about a minute of optimisation at most
MAX_LIMITS_PASSAGES = 2_000  # the "limits" timing plans and checks up to ~50 times
log = logging.getLogger(__name__)
# The 422 ``type`` of a problem with an uploaded file itself (TrackFileError.kind), and what the
# client does about a missing gate library.
_UPLOAD_ERROR_TYPES = {"too_large": "too_large", "missing": "missing"}
_MISSING_LIBRARY_REMEDY = " as the field 'gates'"


def invalid(loc: str, msg: str, kind: str = "value_error") -> RequestValidationError:
    """A 422 naming the request field ``loc`` (the error handler renders it)."""
    return RequestValidationError([{"loc": ("body", loc), "msg": msg, "type": kind}])


# --- tracks ------------------------------------------------------------------------------------

def track_from_body(body: TrackIn) -> Track:
    """The full track@1 check of a (schema-valid) body: exactly the keys the client sent."""
    return track_from_dict(body.model_dump(exclude_unset=True))


def track_document(ident: str, track: Track) -> dict[str, Any]:
    """``{"id", ...track@1}`` as ``track_to_dict`` writes it, and ``warnings`` (a list of
    sentences) when the track has any (:func:`~trackdesigner.app.summary.track_warnings`)."""
    warnings = track_warnings(track)
    return {"id": ident, **track_to_dict(track), **({"warnings": warnings} if warnings else {})}


def _file_problem(exc: TrackFileError) -> RequestValidationError:
    """A 422 at the upload field ``exc.path`` ("file" or "gates")."""
    reason = exc.reason + (_MISSING_LIBRARY_REMEDY if exc.kind == "missing" else "")
    return invalid(exc.path, reason, _UPLOAD_ERROR_TYPES.get(exc.kind, "value_error"))


def upload_text(field: str, data: bytes) -> str:
    """The UTF-8 text of the upload field ``field`` (its size was capped when read), by the one
    track reader's decoding."""
    try:
        return decode_text(data, field, max_bytes=MAX_UPLOAD_BYTES)
    except TrackFileError as exc:
        raise _file_problem(exc) from None


def track_from_upload(filename: str | None, text: str | bytes,
                      library_text: str | bytes | None) -> Track:
    """The track in an uploaded file (its text, or bytes), by the one track reader: its name's
    suffix decides (FlightGoggles challenge .yaml/.yml with the gate library ``library_text``,
    lsy level .toml or track@1 .json). Errors about a whole file name its field, "file" or
    "gates"; errors inside a document its path."""
    try:
        return read_track_text(text, filename, gate_library_text=library_text, label="file",
                               gate_library_label="gates", max_bytes=MAX_UPLOAD_BYTES)
    except TrackFileError as exc:
        raise _file_problem(exc) from None


# --- trajectories ------------------------------------------------------------------------------

def planner_inputs(req: TrajectoryRequest) -> tuple[PlannerOptions, TimingSpec, Vehicle]:
    """Planner options, timing and vehicle of a (validated) request."""
    minimize = DERIVATIVE_NAMES[req.minimize] if req.minimize else min(4, req.degree - 1)
    continuity = (DERIVATIVE_NAMES[req.continuity] if req.continuity
                  else min(ACCELERATION, (req.degree - 1) // 2))
    vehicle = get_vehicle(req.vehicle)
    options = PlannerOptions(degree=req.degree, minimize=minimize, continuity=continuity,
                             within_opening=req.within_opening,
                             opening_fraction=req.opening_fraction, hover=req.hover,
                             yaw=resolve_yaw(req.yaw, vehicle.limits.max_yaw_rate_rad_s))
    if req.optimize_time:
        timing = TimingSpec(optimize=True, alpha=req.alpha, lap_time_s=req.lap_time)
    elif req.race:
        timing = TimingSpec(mode="race", limit_margin=req.margin, pieces=req.pieces,
                            passage=req.race_gates)
    elif req.within_limits:
        timing = TimingSpec(mode="limits", limit_margin=req.margin)
    else:
        assert req.speed is not None
        timing = TimingSpec(speed_mps=req.speed)
    return options, timing, vehicle


def plan(track: Track, req: TrajectoryRequest) -> tuple[PlanResult, float]:
    """Plan ``track`` as ``req`` asks; the result (feasibility always checked) and the time
    the planning took in ms.

    Raises:
        RequestValidationError: the track has more passages than the API plans (or, for the
            time optimisation, optimises), or ``lap_time`` is out of reach.
        PlanningError: the planner cannot solve it (also for a numerical breakdown).
    """
    if len(track.passages) > MAX_PLAN_PASSAGES:
        raise RequestValidationError([{
            "loc": ("path", "id"), "type": "too_large",
            "msg": f"the track has {len(track.passages)} passages (gates x laps); the API "
                   f"plans at most {MAX_PLAN_PASSAGES}"}])
    if req.optimize_time and len(track.passages) > MAX_OPTIMIZE_PASSAGES:
        raise invalid("optimize_time", f"the time optimisation takes at most "
                                       f"{MAX_OPTIMIZE_PASSAGES} passages (gates x laps), the "
                                       f"track has {len(track.passages)}: give speed instead",
                      "too_large")
    if req.within_limits and len(track.passages) > MAX_LIMITS_PASSAGES:
        raise invalid("timing", f"the timing within the limits takes at most "
                                f"{MAX_LIMITS_PASSAGES} passages (gates x laps), the track has "
                                f"{len(track.passages)}: give speed instead", "too_large")
    if req.race and len(track.passages) > MAX_RACE_PASSAGES:
        raise invalid("timing", f"the race line takes at most {MAX_RACE_PASSAGES} passages "
                                f"(gates x laps), the track has {len(track.passages)}: give "
                                "timing \"limits\" instead", "too_large")
    if req.lap_time is not None:
        # as planned: from the effective start, and the hover's braking segment
        segments = len(with_effective_start(track).waypoint_positions()) - 1 + int(req.hover)
        low, high = segments * MIN_DURATION_S, segments * MAX_DURATION_S
        if segments > 0 and not low <= req.lap_time <= high:
            raise invalid("lap_time", f"must be {low:g}-{high:g} s for this track: {segments} "
                                      f"segments of {MIN_DURATION_S:g}-{MAX_DURATION_S:g} s")
    options, timing, vehicle = planner_inputs(req)
    t0 = time.perf_counter()
    try:
        result = plan_trajectory(track, options, timing,
                                 limits=vehicle.limits
                                 if req.feasible or req.within_limits or req.race else None,
                                 make_feasible=req.feasible,
                                 clearance=clearance_for(vehicle))
    except TrackDesignerError:
        raise
    except (np.linalg.LinAlgError, ArithmeticError, ValueError) as exc:
        # A numerical breakdown inside the planner: the client gets its reason (422), the
        # log the traceback (it may be a planner bug worth fixing).
        log.exception("planner failed on track %r", track.name)
        raise PlanningError(f"the planner failed: {type(exc).__name__}: {exc}") from None
    solve_ms = (time.perf_counter() - t0) * 1e3
    return checked(result, vehicle.limits, track=track, clearance=clearance_for(vehicle)), solve_ms


def trajectory_response(ident: str, track: Track, req: TrajectoryRequest, result: PlanResult,
                        solve_ms: float) -> dict[str, Any]:
    """The trajectory@1 document and the ``solve --json`` summary of a planning result."""
    assert result.feasibility is not None
    summary = finite_json(plan_summary(track, result, solve_ms))
    summary.setdefault("timing", None)
    summary.setdefault("within_limits", None)
    summary.setdefault("race", None)
    return {"trajectory": trajectory_to_dict(result.trajectory), **summary,
            "track_id": ident, "vehicle": req.vehicle}
