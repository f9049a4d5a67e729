"""Request and response models of the simulation and live routes (pydantic stays here, at the
REST boundary; the rest of the server works on
:class:`~trackdesigner.app.flight.FlightSpec`).

Requests are strict: numbers must be JSON numbers (no booleans or strings), finite, in range;
vectors have exactly three entries; unknown fields are refused.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    Tag,
    ValidationInfo,
    field_validator,
)
from pydantic_core import PydanticCustomError

from trackdesigner.app.flight import FlightSpec
from trackdesigner.core.control.mpc import RACE_MPC, MPCConfig
from trackdesigner.core.errors import InvalidOptionError
from trackdesigner.core.geometry.types import vec3
from trackdesigner.core.planning.pipeline import (
    DEFAULT_LIMIT_MARGIN,
    DEFAULT_SPEED_MPS,
    RACE_LIMIT_MARGIN,
)
from trackdesigner.core.planning.race import RACE_PIECES
from trackdesigner.core.sim.disturbances import MAX_GUST_TIME_CONSTANT_S, MAX_WIND_MPS, WindConfig
from trackdesigner.core.vehicle.params import PRESETS
from trackdesigner.server.api.live import MAX_TIME_SCALE, MIN_TIME_SCALE

MAX_SPEED_MPS = 50.0
MAX_SEED = 2**32 - 1
MAX_ID_CHARS = 200

_STRICT = ConfigDict(strict=True, extra="forbid")
Number = Annotated[float, Field(allow_inf_nan=False)]
Vector3 = Annotated[list[Number], Field(min_length=3, max_length=3,
                                        description="[x, y, z] (world frame, m/s)")]


class WindModel(BaseModel):
    """Mean wind plus Gauss-Markov gusts."""

    model_config = _STRICT

    mean: Vector3 = Field(default_factory=lambda: [0.0, 0.0, 0.0],
                          description="mean wind [vx, vy, vz], m/s")
    gust_std: Annotated[float, Field(ge=0.0, le=MAX_WIND_MPS, allow_inf_nan=False)] = Field(
        0.0, description="gust standard deviation per axis, m/s")
    tau: Annotated[float, Field(gt=0.0, le=MAX_GUST_TIME_CONSTANT_S, allow_inf_nan=False)] = \
        Field(2.0, description="gust time constant, s")

    @field_validator("mean")
    @classmethod
    def _mean_speed(cls, mean: list[float]) -> list[float]:
        speed = math.hypot(*mean)
        if speed > MAX_WIND_MPS:
            raise PydanticCustomError("wind_too_strong", "mean wind speed {speed} m/s exceeds "
                                      "{limit} m/s", {"speed": f"{speed:g}",
                                                      "limit": f"{MAX_WIND_MPS:g}"})
        return mean


def _wind_kind(value: Any) -> str | None:
    if isinstance(value, list | tuple):
        return "vector"
    if isinstance(value, dict | WindModel):
        return "gusts"
    return None


_WIND_FORMS = 'wind must be [vx, vy, vz] or {"mean": [..], "gust_std": s, "tau": s}'
Wind = Annotated[Annotated[Vector3, Tag("vector")] | Annotated[WindModel, Tag("gusts")],
                 Discriminator(_wind_kind, custom_error_type="wind_type",
                               custom_error_message=_WIND_FORMS)]


def _wind_config(w: list[float] | WindModel | None) -> WindConfig:
    if w is None:
        return WindConfig()
    if isinstance(w, WindModel):
        return WindConfig(vec3(w.mean), w.gust_std, w.tau)
    return WindConfig(vec3(w))


class FlightRequest(BaseModel):
    """How to fly: controller, speed, vehicle, wind, seed."""

    model_config = _STRICT

    controller: Literal["lqr", "mpc"] = Field("mpc", description="outer controller")
    timing: Literal["limits", "race"] | None = Field(
        None, description="\"limits\": the fastest durations, segment by segment, within "
                          "limit_margin of the vehicle's limits (also the default without "
                          "speed); \"race\": the race line (planned before the flight: "
                          "seconds to tens of seconds)")
    limit_margin: Annotated[float, Field(gt=0.0, le=1.0, allow_inf_nan=False)] | None = Field(
        None, description=f"fraction of every limit the \"limits\" and \"race\" timings plan "
                          f"to (default {DEFAULT_LIMIT_MARGIN:g}, for \"race\" "
                          f"{RACE_LIMIT_MARGIN:g})")
    pieces: Annotated[int, Field(ge=1, le=8)] = Field(
        RACE_PIECES, description="the race line's polynomial pieces per gate segment")
    speed: Annotated[float, Field(gt=0.0, le=MAX_SPEED_MPS, allow_inf_nan=False)] | None = \
        Field(None, description="constant planning speed along the straight lines, m/s "
                                "(without it: the \"limits\" timing)")
    vehicle: Annotated[str, Field(min_length=1, max_length=64)] = Field(
        "racer", description=f"vehicle preset ({', '.join(sorted(PRESETS))})")
    wind: Wind | None = Field(None, description="[vx, vy, vz] m/s, or mean plus gusts")
    seed: Annotated[int, Field(ge=0, le=MAX_SEED)] = Field(
        0, description="seed of the random draws (wind gusts)")
    drag_compensation: bool = Field(True, description="add the known drag at the reference "
                                                      "velocity to the command")
    disturbance_observer: bool = Field(
        True, description="estimate the unmodelled acceleration (wind, model errors) and take "
                          "it off the command: offset-free LQR and MPC (false: the paper's)")
    ilc: bool = Field(False, description="learn across laps (iterative learning control): "
                                         "each lap's reference corrected by the last lap's "
                                         "error, on a closed multi-lap track")
    feasible: bool = Field(False, description="stretch the timing until the trajectory meets "
                                              "the vehicle's limits")

    @field_validator("pieces")
    @classmethod
    def _pieces_for_race(cls, value: int, info: ValidationInfo) -> int:
        if value != RACE_PIECES and info.data.get("timing") != "race":
            raise PydanticCustomError("race_option", 'pieces is an option of timing: "race"')
        return value

    @field_validator("speed")
    @classmethod
    def _speed_or_limits(cls, value: float | None, info: ValidationInfo) -> float | None:
        timing = info.data.get("timing")
        if value is not None and timing is not None:
            raise PydanticCustomError("timing_conflict",
                                      'give speed or timing: "{timing}", not both',
                                      {"timing": timing})
        return value

    @field_validator("vehicle")
    @classmethod
    def _known_vehicle(cls, name: str) -> str:
        if name not in PRESETS:
            raise PydanticCustomError("unknown_vehicle", "unknown vehicle {name}; known: {known}",
                                      {"name": repr(name), "known": ", ".join(sorted(PRESETS))})
        return name

    @field_validator("wind")
    @classmethod
    def _valid_wind(cls, wind: list[float] | WindModel | None) -> list[float] | WindModel | None:
        try:
            _wind_config(wind)
        except InvalidOptionError as exc:
            raise PydanticCustomError("invalid_wind", "{reason}", {"reason": str(exc)}) from None
        return wind

    def wind_config(self) -> WindConfig:
        return _wind_config(self.wind)

    def to_spec(self) -> FlightSpec:
        """The flight (a race line flown by the MPC at ``RACE_MPC``, else the paper's)."""
        speed = DEFAULT_SPEED_MPS if self.speed is None else self.speed
        mpc = RACE_MPC if self.timing == "race" else MPCConfig()
        return FlightSpec(controller=self.controller, speed_mps=speed,
                          vehicle=self.vehicle, wind=self.wind_config(), seed=self.seed,
                          drag_compensation=self.drag_compensation,
                          disturbance_observer=self.disturbance_observer, ilc=self.ilc,
                          feasible=self.feasible,
                          timing_mode=self.timing_mode, limit_margin=self.margin,
                          pieces=self.pieces, mpc_horizon=mpc.horizon, mpc_rate_hz=mpc.rate_hz)

    @property
    def timing_mode(self) -> str:
        """``"speed"`` with a speed, else the timing asked for (default ``"limits"``)."""
        return "speed" if self.speed is not None else (self.timing or "limits")

    @property
    def margin(self) -> float:
        """``limit_margin``, or its default for the timing."""
        if self.limit_margin is not None:
            return self.limit_margin
        return RACE_LIMIT_MARGIN if self.timing == "race" else DEFAULT_LIMIT_MARGIN


class SimulationRequest(FlightRequest):
    """``POST /tracks/{id}/simulations``."""


class LiveRequest(FlightRequest):
    """``PUT /live``: the live flight's track (null: the built-in) and how to fly it."""

    track_id: Annotated[str, Field(min_length=1, max_length=MAX_ID_CHARS)] | None = Field(
        None, description="a stored track's id, or null for the built-in track")


class LiveControls(BaseModel):
    """``PATCH /live``: the live flight's clock (omitted or null: unchanged). The time scale is
    applied first, then the pause."""

    model_config = _STRICT

    time_scale: Annotated[float, Field(ge=MIN_TIME_SCALE, le=MAX_TIME_SCALE,
                                       allow_inf_nan=False)] | None = Field(
        None, description=f"simulated seconds per wall-clock second, {MIN_TIME_SCALE}-"
                          f"{MAX_TIME_SCALE}")
    paused: bool | None = Field(None, description="true: freeze the flight; false: resume it")


class SimulationCreated(BaseModel):
    id: str
    status: str
    track_id: str


class SimulationStatus(BaseModel):
    id: str
    track_id: str | None
    status: Literal["queued", "running", "done", "failed"]
    progress: float = Field(description="fraction of the flight simulated, 0-1")
    metrics: dict[str, Any] | None = Field(description="the `simulate --json` object")
    error: str | None
    log_available: bool


class SimulationSummary(BaseModel):
    id: str
    track_id: str | None
    status: str
    progress: float


class LiveStatus(BaseModel):
    track_id: str | None = Field(description="null: the built-in track")
    track_name: str
    controller: str
    speed: float = Field(description="the constant speed (timing \"speed\"), or the target "
                                     "mean speed of the optimised timing")
    timing: Literal["speed", "optimize", "limits", "race"] = Field(
        "limits", description="how the durations are chosen")
    limit_margin: float = Field(DEFAULT_LIMIT_MARGIN, description="fraction of the limits the "
                                                                  "\"limits\" and \"race\" "
                                                                  "timings plan to")
    pieces: int = Field(RACE_PIECES, description="the race line's pieces per gate segment")
    vehicle: str
    wind: dict[str, Any]
    seed: int
    drag_compensation: bool
    disturbance_observer: bool = Field(True, description="the LQR's and the MPC's disturbance "
                                                         "observer is on")
    ilc: bool = Field(False, description="the flight learns across laps")
    stretch_to_limits: bool = Field(description="the timing is stretched until the vehicle's "
                                                "limits hold (the request's feasible option)")
    feasible: bool | None = Field(description="the plan's verdict: within the vehicle's limits "
                                              "(null while it is being checked)")
    planner: dict[str, Any] = Field(description="degree, minimize (a derivative's name), "
                                                "within_opening (the designer's panel sets them)")
    optimize: bool = Field(description="durations optimised (else constant speed)")
    alpha: float | None = Field(description="the optimisation's time weight, if set")
    lap_time_s: float | None = Field(description="the optimisation's target lap time, if set")
    mpc_horizon: int = Field(description="MPC prediction steps")
    mpc_rate_hz: float = Field(description="MPC control rate")
    running: bool = Field(description="the live flight thread is flying")
    rate_hz: float = Field(description="messages per second on /live/stream")
    flight: int = Field(description="how many times the flight (re)started")
    paused: bool = Field(description="simulated time is frozen (POST /live/pause)")
    time_scale: float = Field(description="simulated seconds per wall-clock second")
    state: dict[str, Any] | None = Field(description="the latest /live/stream message")
