"""The REST boundary's pydantic models (the OpenAPI schema); the core never sees them.

Request models are strict (no booleans or strings as numbers), refuse non-finite numbers and
unknown keys, and mirror ``trackdesigner/track@1`` (lengths, ranges) so that the OpenAPI schema
describes the real document. They are a first gate only: every track body is then read by
:func:`trackdesigner.io.formats.track_json.track_from_dict` (see ``convert.py``), which checks what
a schema cannot (a zero quaternion, quaternion together with Euler angles, laps on open tracks).
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    SerializerFunctionWrapHandler,
    ValidationInfo,
    field_validator,
    model_serializer,
)

from trackdesigner.core.planning.pipeline import DEFAULT_LIMIT_MARGIN, RACE_LIMIT_MARGIN
from trackdesigner.core.planning.race import RACE_PIECES
from trackdesigner.core.track.model import (
    MAX_ANGLE_DEG,
    MAX_COORDINATE_M,
    MAX_GATE_SIZE_M,
    MAX_GATES,
    MAX_LAPS,
)
from trackdesigner.core.track.model import MAX_NAME_CHARS as MAX_NAME
from trackdesigner.core.vehicle.params import PRESETS
from trackdesigner.io.formats.track_json import (
    DEFAULT_GATE_SIZE_M,
    MAX_QUATERNION_COMPONENT,
    TRACK_FORMAT,
)

STRICT = ConfigDict(strict=True, extra="forbid", allow_inf_nan=False)
ID_DESCRIPTION = "Track id: 32 lower-case hex digits (anything else is 404)"
MAX_SPEED_MPS = 1000.0
MAX_ALPHA = 1.0e12
MAX_LAP_TIME_S = 1.0e6
VEHICLES = tuple(sorted(PRESETS))

Name = Annotated[str, Field(min_length=1, max_length=MAX_NAME)]
Coordinate = Annotated[float, Field(ge=-MAX_COORDINATE_M, le=MAX_COORDINATE_M)]
Position = Annotated[list[Coordinate], Field(min_length=3, max_length=3,
                                             description="[x, y, z] in metres, world frame, z up")]
Angle = Annotated[float, Field(ge=-MAX_ANGLE_DEG, le=MAX_ANGLE_DEG)]
Size = Annotated[float, Field(gt=0.0, le=MAX_GATE_SIZE_M)]
Component = Annotated[float, Field(ge=-MAX_QUATERNION_COMPONENT, le=MAX_QUATERNION_COMPONENT)]
Quaternion = Annotated[list[Component], Field(
    min_length=4, max_length=4,
    description="[w, x, y, z], normalised by the reader; not all zero; not with yaw/pitch/roll")]


# --- tracks ------------------------------------------------------------------------------------

class StartIn(BaseModel):
    """Take-off pose, at rest."""

    model_config = STRICT
    position: Position
    yaw_deg: Angle = 0.0


class GateIn(BaseModel):
    """A gate: centre, orientation (Euler angles in degrees, intrinsic z-y'-x'', or a
    quaternion) and opening; its local +x is the direction of flight."""

    model_config = STRICT
    name: Name | None = None
    position: Position
    yaw_deg: Angle = 0.0
    pitch_deg: Angle = 0.0
    roll_deg: Angle = 0.0
    quaternion: Quaternion | None = None
    width: Size = DEFAULT_GATE_SIZE_M
    height: Size = DEFAULT_GATE_SIZE_M
    border: Size = Field(0.1, description="width of the frame around the opening, m")
    shape: Literal["rectangle", "sphere"] = Field(
        "rectangle", description="sphere: a waypoint to pass within radius (no frame)")
    radius: Size | None = Field(None, description="the sphere's radius, m (sphere only)")


class PoleIn(BaseModel):
    """A vertical cylinder from the ground up to ``position[2]``."""

    model_config = STRICT
    kind: Literal["pole"]
    position: Position = Field(description="[x, y, top z], m")
    radius: Size


class BoxIn(BaseModel):
    """An upright box turned by ``yaw_deg`` about world z."""

    model_config = STRICT
    kind: Literal["box"]
    position: Position = Field(description="centre [x, y, z], m")
    size: Position = Field(description="[sx, sy, sz], m")
    yaw_deg: Angle = 0.0


class ArenaIn(BaseModel):
    """The flight volume (the ground z = 0 always holds)."""

    model_config = STRICT
    lower: Position
    upper: Position


class TrackIn(BaseModel):
    """A ``trackdesigner/track@1`` document (see docs/track-format.md)."""

    model_config = ConfigDict(**STRICT, json_schema_extra={"examples": [{
        "format": TRACK_FORMAT, "name": "two gates", "closed": False, "laps": 1,
        "start": {"position": [0.0, 0.0, 0.5], "yaw_deg": 0.0},
        "gates": [{"name": "G1", "position": [10.0, 0.0, 2.0], "yaw_deg": 0.0},
                  {"name": "G2", "position": [20.0, 5.0, 2.0], "yaw_deg": 30.0}]}]})
    format: Literal["trackdesigner/track@1"] = TRACK_FORMAT
    name: Name
    closed: bool = False
    laps: Annotated[int, Field(ge=1, le=MAX_LAPS, description="> 1 needs closed: true")] = 1
    start: StartIn | None = None
    gates: Annotated[list[GateIn], Field(min_length=1, max_length=MAX_GATES)]
    obstacles: Annotated[list[Annotated[PoleIn | BoxIn, Field(discriminator="kind")]],
                         Field(max_length=MAX_GATES)] = []
    arena: ArenaIn | None = None


class StartOut(BaseModel):
    position: list[float]
    yaw_deg: float


def _without_absent(handler: SerializerFunctionWrapHandler, value: BaseModel,
                    keys: tuple[str, ...]) -> dict[str, Any]:
    """The model's dict without the optional ``keys`` it does not have (as the writer)."""
    out: dict[str, Any] = handler(value)
    for key in keys:
        if out.get(key) is None:
            out.pop(key, None)
    return out


class GateOut(BaseModel):
    """A gate as the writer writes it: a rectangle with its pose and opening (and its border
    when not 0.1), or a sphere waypoint with its position and radius only."""

    name: str | None = None
    position: list[float]
    yaw_deg: float | None = None
    pitch_deg: float | None = None
    roll_deg: float | None = None
    width: float | None = None
    height: float | None = None
    border: float | None = Field(None, description="written when not 0.1")
    shape: Literal["sphere"] | None = Field(None, description="written for spheres only")
    radius: float | None = None

    @model_serializer(mode="wrap")
    def _drop_defaults(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        return _without_absent(handler, self, ("yaw_deg", "pitch_deg", "roll_deg", "width",
                                               "height", "border", "shape", "radius"))


class ObstacleOut(BaseModel):
    kind: Literal["pole", "box"]
    position: list[float]
    radius: float | None = None
    size: list[float] | None = None
    yaw_deg: float | None = None

    @model_serializer(mode="wrap")
    def _drop_absent(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        return _without_absent(handler, self, ("radius", "size", "yaw_deg"))


class ArenaOut(BaseModel):
    lower: list[float]
    upper: list[float]


class TrackPublic(BaseModel):
    """A stored track: its id and the track@1 document as the server writes it (orientation as
    yaw/pitch/roll, every default filled in)."""

    id: str = Field(description=ID_DESCRIPTION)
    format: str
    name: str
    closed: bool
    laps: int
    start: StartOut | None = None
    gates: list[GateOut]
    obstacles: list[ObstacleOut] | None = None
    arena: ArenaOut | None = None
    warnings: list[str] | None = Field(
        None, description="what is odd about the track though it is valid, in words (e.g. "
                          "\"the frame of G3 reaches 0.12 m into the ground\"); only when "
                          "there is something, and not part of track@1: drop it with the id "
                          "before sending the document back")

    @model_serializer(mode="wrap")
    def _drop_absent(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        return _without_absent(handler, self, ("obstacles", "arena", "warnings"))


class TrackSummary(BaseModel):
    id: str = Field(description=ID_DESCRIPTION)
    name: str
    gate_count: int


class ErrorItem(BaseModel):
    loc: str = Field(description="the offending field, e.g. gates[3].position[1] ('' = whole)")
    msg: str
    type: str


class ErrorBody(BaseModel):
    """Every 4xx answer: what is wrong and where."""

    detail: list[ErrorItem]


ERROR_RESPONSES: dict[int | str, dict[str, Any]] = {
    404: {"model": ErrorBody, "description": "No track with this id"},
    413: {"model": ErrorBody, "description": "Request body over the size limit"},
    422: {"model": ErrorBody, "description": "Invalid input, naming the field and the reason"},
}


# --- trajectories ------------------------------------------------------------------------------

_NOT_RACE = {"pieces": {"const": RACE_PIECES}, "race_gates": {"const": "set"}}


def _timing_variant(knob: str, optimize: bool, timing: str | None = None) -> dict[str, Any]:
    """One of the request shapes, for the OpenAPI schema (the validators enforce it); the
    race line's options only with ``timing: "race"``, which takes no ``feasible``."""
    others = [{"required": [k]} for k in ("speed", "alpha", "lap_time", "timing") if k != knob]
    props: dict[str, Any] = {"optimize_time": {"const": optimize}}
    if timing is not None:
        props["timing"] = {"const": timing}
    props.update({"feasible": {"const": False}} if timing == "race" else _NOT_RACE)
    return {"required": [knob, "optimize_time"] if optimize else [knob],
            "properties": props, "not": {"anyOf": others}}


def _default_timing_variant() -> dict[str, Any]:
    """No timing given: within the vehicle's limits (the default)."""
    return {"properties": {"optimize_time": {"const": False}, **_NOT_RACE},
            "not": {"anyOf": [{"required": [k]} for k in ("speed", "alpha", "lap_time",
                                                          "timing")]}}


class TrajectoryRequest(BaseModel):
    """How to plan: ``speed`` (constant speed along the straight lines), ``optimize_time:
    true`` with exactly one of ``alpha`` and ``lap_time``, ``timing: "limits"`` (the
    fastest durations, segment by segment, within ``limit_margin`` of the vehicle's limits;
    also what a request with none of them gets) or ``timing: "race"`` (the race line: the
    lap-time-optimal trajectory within ``limit_margin`` of the limits, gates as sets,
    ``pieces`` polynomial pieces per gate segment; seconds to tens of seconds)."""

    model_config = ConfigDict(**STRICT, json_schema_extra={
        "examples": [{"timing": "limits"}, {"speed": 8.0},
                     {"optimize_time": True, "lap_time": 20.0},
                     {"timing": "race", "vehicle": "cpc", "pieces": 2}],
        "oneOf": [_timing_variant("speed", False), _timing_variant("alpha", True),
                  _timing_variant("lap_time", True),
                  _timing_variant("timing", False, "limits"),
                  _timing_variant("timing", False, "race"), _default_timing_variant()]})
    # Field order matters: each validator sees the fields declared before it.
    timing: Literal["limits", "race"] | None = Field(
        None, description="\"limits\": the fastest durations, segment by segment, within "
                          "limit_margin of the vehicle's limits (the default without speed "
                          "and optimize_time); \"race\": the race line")
    limit_margin: Annotated[float, Field(gt=0.0, le=1.0)] | None = Field(
        None, description=f"fraction of every limit the \"limits\" and \"race\" timings plan "
                          f"to (default {DEFAULT_LIMIT_MARGIN:g}, for \"race\" "
                          f"{RACE_LIMIT_MARGIN:g})")
    pieces: Annotated[int, Field(ge=1, le=8)] = Field(
        RACE_PIECES, description="the race line's polynomial pieces per gate segment (1: a "
                                 "quick preview)")
    race_gates: Literal["set", "centre"] = Field(
        "set", description="the race line passes anywhere inside each opening (set) or "
                           "through the centres (centre)")
    optimize_time: bool = Field(False, description="optimise the segment durations: "
                                                   "cost + alpha * total time")
    alpha: Annotated[float, Field(gt=0.0, le=MAX_ALPHA)] | None = Field(
        None, validate_default=True, description="time weight of optimize_time (cost units/s)")
    lap_time: Annotated[float, Field(gt=0.0, le=MAX_LAP_TIME_S)] | None = Field(
        None, validate_default=True, description="target total time of optimize_time, seconds")
    speed: Annotated[float, Field(gt=0.0, le=MAX_SPEED_MPS)] | None = Field(
        None, validate_default=True, description="constant speed along the lines, m/s")
    degree: Literal[3, 5, 7, 9] = Field(5, description="polynomial degree per segment")
    minimize: Literal["acceleration", "jerk", "snap"] | None = Field(
        None, validate_default=True,
        description="derivative whose squared integral is minimised (default: snap; "
                    "acceleration for degree 3)")
    continuity: Literal["velocity", "acceleration", "jerk", "snap"] | None = Field(
        None, validate_default=True,
        description="highest derivative continuous at the junctions (default: acceleration, "
                    "at most (degree - 1) / 2)")
    within_opening: bool = Field(False, description="pass anywhere in the central part of "
                                                    "each opening, not its centre")
    opening_fraction: Annotated[float, Field(ge=0.0, le=1.0)] = 0.5
    hover: bool = Field(True, description="after the last passage, brake to rest at a hover "
                                          "point (false: end at the last gate, at speed, as "
                                          "the paper)")
    yaw: Literal["auto", "forward", "zero"] = Field(
        "auto", description="forward: facing the velocity; zero: yaw 0 (the paper); auto: "
                            "forward unless the vehicle's yaw-rate limit is below 1 rad/s, "
                            "then zero")
    vehicle: Annotated[str, Field(max_length=100, json_schema_extra={"enum": list(VEHICLES)})] = (
        Field("racer", description="vehicle preset whose limits the trajectory is checked "
                                   "against"))
    feasible: bool = Field(False, description="stretch the timing until the vehicle's limits "
                                              "are met")

    @field_validator("alpha", "lap_time")
    @classmethod
    def _knob_needs_optimize(cls, value: float | None, info: ValidationInfo) -> float | None:
        if value is not None and not info.data.get("optimize_time", False):
            raise ValueError(f"{info.field_name} needs optimize_time: true")
        if info.field_name == "lap_time":
            alpha = info.data.get("alpha")
            if value is not None and alpha is not None:
                raise ValueError("give alpha or lap_time, not both")
            if value is None and alpha is None and info.data.get("optimize_time", False):
                raise ValueError("optimize_time needs alpha or lap_time")
        return value

    @field_validator("pieces", "race_gates")
    @classmethod
    def _race_options(cls, value: Any, info: ValidationInfo) -> Any:
        default = RACE_PIECES if info.field_name == "pieces" else "set"
        if value != default and info.data.get("timing") != "race":
            raise ValueError(f"{info.field_name} is an option of timing: \"race\"")
        return value

    @field_validator("optimize_time")
    @classmethod
    def _optimize_or_limits(cls, value: bool, info: ValidationInfo) -> bool:
        timing = info.data.get("timing")
        if value and timing is not None:
            raise ValueError(f"give optimize_time or timing: \"{timing}\", not both")
        return value

    @field_validator("speed")
    @classmethod
    def _speed_or_optimize(cls, value: float | None, info: ValidationInfo) -> float | None:
        optimize = info.data.get("optimize_time", False)
        if optimize and value is not None:
            raise ValueError("give speed or optimize_time, not both (with optimize_time the "
                             "timing comes from alpha or lap_time)")
        timing = info.data.get("timing")
        if value is not None and timing is not None:
            raise ValueError(f"give speed or timing: \"{timing}\", not both")
        return value

    @field_validator("feasible")
    @classmethod
    def _feasible_not_race(cls, value: bool, info: ValidationInfo) -> bool:
        if value and info.data.get("timing") == "race":
            raise ValueError("the race line is certified and slowed down where needed by "
                             "itself: give timing: \"race\" without feasible")
        return value

    @property
    def within_limits(self) -> bool:
        """The ``"limits"`` timing: asked for, or no timing given."""
        return self.timing == "limits" or (self.timing is None and not self.optimize_time
                                           and self.speed is None)

    @property
    def race(self) -> bool:
        """The ``"race"`` timing."""
        return self.timing == "race"

    @property
    def margin(self) -> float:
        """``limit_margin``, or its default for the timing."""
        if self.limit_margin is not None:
            return self.limit_margin
        return RACE_LIMIT_MARGIN if self.race else DEFAULT_LIMIT_MARGIN

    @field_validator("minimize")
    @classmethod
    def _minimize_below_degree(cls, value: str | None, info: ValidationInfo) -> str | None:
        degree = info.data.get("degree", 5)
        if value is not None and value != "acceleration" and degree < 5:
            raise ValueError(f"degree {degree} can minimise acceleration only")
        return value

    @field_validator("continuity")
    @classmethod
    def _continuity_fits_degree(cls, value: str | None, info: ValidationInfo) -> str | None:
        degree = info.data.get("degree", 5)
        order = {"velocity": 1, "acceleration": 2, "jerk": 3, "snap": 4}
        if value is not None and order[value] > (degree - 1) // 2:
            raise ValueError(f"degree {degree} keeps at most derivative {(degree - 1) // 2} "
                             f"continuous, not {value}")
        return value

    @field_validator("vehicle")
    @classmethod
    def _known_vehicle(cls, value: str) -> str:
        if value not in PRESETS:
            raise ValueError(f"unknown vehicle {value[:100]!r}; known: {', '.join(VEHICLES)}")
        return value


class TrajectoryDoc(BaseModel):
    """A ``trackdesigner/trajectory@1`` document."""

    format: str
    degree: int
    durations: list[float]
    coefficients: list[list[list[float]]] = Field(description="[segment][axis x,y,z][power]")
    gate_times: list[float]
    yaw: list[list[float]] = Field(description="[segment][power], radians")
    cost: float | None = None


class ViolationOut(BaseModel):
    kind: str
    t_start_s: float
    t_end_s: float
    segment: int
    worst: float | None
    limit: float | None
    units: str


class TimingOut(BaseModel):
    iterations: int
    converged: bool
    reason: str
    alpha: float | None


class LimitsTimingOut(BaseModel):
    """The ``"limits"`` timing's record."""

    margin: float
    iterations: int
    converged: bool
    reason: str
    lap_time_s: float
    constant_speed_mps: float = Field(description="the fastest feasible constant speed")
    constant_lap_time_s: float = Field(description="its lap time")
    used_constant_speed: bool = Field(description="the constant speed was as fast and is used")
    feasible: bool = Field(description="the durations met the margin in the check")


class RaceOut(BaseModel):
    """The ``"race"`` timing's record."""

    pieces_per_segment: int
    iterations: int = Field(description="L-BFGS iterations over all rounds")
    evaluations: int
    rounds: int = Field(description="penalty rounds")
    touch_ups: int = Field(description="rounds with dense samples where the check still "
                                       "found a violation")
    max_excess: float = Field(description="the largest normalised limit excess left at the "
                                          "samples")
    cancelled: bool
    rotor_peak_fraction: float | None = Field(
        description="the most loaded rotor's largest thrust over its maximum along the line "
                    "(at the worst yaw; null: the vehicle has no mixer)")
    rotor_floor_fraction: float | None = Field(
        description="the least loaded rotor's smallest thrust over the same maximum")


class TrajectoryResponse(BaseModel):
    """The planned trajectory and the ``trackdesigner solve --json`` summary."""

    trajectory: TrajectoryDoc
    lap_time_s: float = Field(description="time of the last passage (the lap)")
    flight_time_s: float | None = Field(None, description="the whole trajectory: the lap and "
                                                          "the braking to a hover after it")
    solve_ms: float = Field(description="planning time (and, with feasible, the stretching)")
    feasible: bool = Field(description="flyable and within the vehicle's limits")
    flyable: bool | None = Field(None, description="whether the path keeps clear of the "
                                                   "ground, arena, frames and obstacles "
                                                   "(repaired where the QP's did not)")
    violations: list[ViolationOut]
    track: str
    track_id: str
    vehicle: str
    segments: int
    pieces: int | None = Field(None, description="polynomial pieces: more than segments where "
                                                  "the planner split a segment to clear a body")
    gates: int
    passages: int
    path_length_m: float | None
    mean_speed_mps: float | None
    max_speed_mps: float | None
    max_accel_mps2: float | None
    cost: float | None
    method: str
    stretch: float | None
    start_position: list[float]
    warnings: list[str] = Field([], description="what is odd about the track though it is "
                                                "valid, in words (e.g. a gate's frame reaching "
                                                "into the ground)")
    timing: TimingOut | None = None
    within_limits: LimitsTimingOut | None = None
    race: RaceOut | None = None
