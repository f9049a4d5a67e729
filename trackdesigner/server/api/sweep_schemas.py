"""Request and response models of the sweep routes: a sweep request is a simulation request
(:class:`~.sim_schemas.SimulationRequest`: the flight, its ``seed`` seeding the whole sweep)
plus the runs, the perturbation ranges and the state noise. Strict as the other requests:
numbers must be JSON numbers, finite, in range; unknown fields are refused."""

from __future__ import annotations

from dataclasses import replace
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from trackdesigner.app.flight import MAX_FLIGHT_S
from trackdesigner.app.sweep import (
    MAX_GATE_XY_M,
    MAX_GATE_YAW_DEG,
    MAX_GATE_Z_M,
    MAX_MASS_PCT,
    Perturbation,
    SweepSpec,
)
from trackdesigner.core.sim.disturbances import (
    MAX_POSITION_STD_M,
    MAX_VELOCITY_STD_MPS,
    MAX_YAW_STD_RAD,
    NoiseConfig,
)
from trackdesigner.core.track.model import Track
from trackdesigner.server.api.sim_schemas import SimulationRequest

MAX_SWEEP_RUNS = 1000

_STRICT = ConfigDict(strict=True, extra="forbid")


def _range(high: float, description: str, default: float = 0.0) -> Any:
    return Field(default, ge=0.0, le=high, allow_inf_nan=False, description=description)


class PerturbGates(BaseModel):
    """Every gate's uniform perturbation ranges (lsy_drone_racing level 2: 0.15, 0.1, 11.5)."""

    model_config = _STRICT

    xy_m: float = _range(MAX_GATE_XY_M, "each gate's centre moves up to this far along world "
                                        "x and along world y, m")
    z_m: float = _range(MAX_GATE_Z_M, "... and up to this far along world z, m (a gate is "
                                      "never moved so low that its opening is within 0.1 m of "
                                      "the ground)")
    yaw_deg: float = _range(MAX_GATE_YAW_DEG, "each gate turns up to this far about the "
                                              "vertical, degrees")


class NoiseModel(BaseModel):
    """Standard deviations of the noise on the state the controller sees."""

    model_config = _STRICT

    position: float = _range(MAX_POSITION_STD_M, "position noise std, m")
    velocity: float = _range(MAX_VELOCITY_STD_MPS, "velocity noise std, m/s")
    yaw: float = _range(MAX_YAW_STD_RAD, "yaw noise std, rad")


class SweepRequest(SimulationRequest):
    """``POST /tracks/{id}/sweeps``: the flight (as a simulation's; ``seed`` seeds the sweep:
    run i draws from ``[seed, i]``, and the mean wind blows from a random direction per run),
    ``runs``, the gates' and the mass's perturbation ranges and the state noise. The planner
    knows the perturbed track."""

    runs: Annotated[int, Field(ge=1, le=MAX_SWEEP_RUNS)] = Field(
        100, description=f"how many flights, 1-{MAX_SWEEP_RUNS}")
    perturb_gates: PerturbGates = Field(default_factory=PerturbGates,
                                        description="the gates' perturbation ranges")
    perturb_mass_pct: float = _range(MAX_MASS_PCT, "the flying vehicle's mass is off by up to "
                                                   "this many percent (uniform; the "
                                                   "controllers keep the nominal model)")
    noise: NoiseModel = Field(default_factory=NoiseModel,
                              description="noise on the state the controller sees")

    def perturbation(self) -> Perturbation:
        g = self.perturb_gates
        return Perturbation(gate_xy_m=g.xy_m, gate_z_m=g.z_m, gate_yaw_deg=g.yaw_deg,
                            mass_pct=self.perturb_mass_pct)

    def to_sweep_spec(self, track: Track) -> SweepSpec:
        """The sweep of ``track`` (flights up to the server's ``MAX_FLIGHT_S``)."""
        n = self.noise
        flight = replace(self.to_spec(), noise=NoiseConfig(n.position, n.velocity, n.yaw))
        return SweepSpec(track, flight, runs=self.runs, seed=self.seed,
                         perturbation=self.perturbation(), max_flight_s=MAX_FLIGHT_S)


class SweepCreated(BaseModel):
    id: str
    status: str
    track_id: str


class SweepProgress(BaseModel):
    done: int = Field(description="runs finished")
    total: int = Field(description="runs in the sweep")


class SweepStatus(BaseModel):
    id: str
    track_id: str | None
    status: Literal["queued", "running", "done", "failed"]
    progress: SweepProgress
    summary: dict[str, Any] | None = Field(
        description="when done: runs, success_rate, lap_time_s {mean, p50, p90}, "
                    "crash_reasons, outcomes, wall_time_s, runs_per_s (`sweep --json`)")
    runs: list[dict[str, Any]] | None = Field(
        description="when done: every run's record, by index (sweep.json's runs)")
    error: str | None


class SweepSummary(BaseModel):
    id: str
    track_id: str | None
    status: str
    progress: SweepProgress
