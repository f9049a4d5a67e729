"""Linear MPC on the flat model (the paper's main controller), condensed and solved by OSQP.

Prediction over N steps of the controller period with the flat model of :mod:`flat_model`;
cost

    sum_{k=1}^{N-1} |x_k - r_k|_Q^2 + |x_N - r_N|_S^2 + sum_{k=0}^{N-1} |u_k - u_ref,k|_R^2

with the reference states ``r_k`` sampled over the whole horizon and the reference inputs
``u_ref = [a_ref, psi_rate_ref]`` as the inputs' nominal values. The inputs are the only
variables (condensed form: 4N of them, a dense 4N x 4N Hessian built once). Chosen by measurement
(``benchmarks/mpc_forms.py``: OSQP on the same constrained problems from a flight at 11 m/s):
against the sparse form (states and inputs as variables, 11N of them) it solved about 2.7x
faster at N = 10 and 1.2x at N = 20, and it makes the unconstrained optimum a matrix-vector
product.

Bounds on the commanded specific thrust ``f = u_a + d + g e_z`` (``d``: the drag compensation)
as linear inequalities that are an *inscribed* polyhedron of the true set {tilt <= max tilt,
|f| <= max thrust, f_z >= f_min}: for ``AZIMUTHS`` directions n_i in the horizontal plane the
radial part ``r_i = n_i . f_xy / cos(pi / AZIMUTHS)`` (>= |f_xy| for the nearest n_i) must lie
in the (r, f_z) polygon inscribed in the cone-and-sphere section (``CHORDS`` chords of the
thrust sphere); the yaw rate is boxed. Inscribed means every command the MPC accepts is within
the vehicle's limits; it gives away at most 1 - cos(pi/8) = 7.6 % of the tilt range.

Per step only vectors change: OSQP's linear term and the upper bounds (which carry the drag
compensation). If the unconstrained optimum satisfies the bounds it *is* the constrained one
(no OSQP call); otherwise OSQP solves, warm-started with the previous plan shifted by one step.
A failed solve falls back to the previous plan's next input (then to the LQR) and is counted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from trackdesigner.core.control.base import ControlLimits, ControlOutput, Horizon, Reference
from trackdesigner.core.control.flat_model import N_INPUT, N_STATE, drag_accel, flat_model
from trackdesigner.core.control.lqr import PAPER_Q, PAPER_R, LQRController
from trackdesigner.core.errors import InvalidOptionError
from trackdesigner.core.geometry.types import FloatArray
from trackdesigner.core.vehicle.params import GRAVITY_MPS2, Vehicle

AZIMUTHS = 8
CHORDS = 2
MIN_SPECIFIC_THRUST_MPS2 = 0.5  # keep the thrust direction defined


@dataclass(frozen=True)
class MPCConfig:
    """MPC settings (the paper's: N = 10 at 20 Hz, Q, R, S = 10 Q).

    Attributes:
        horizon: Prediction steps N.
        rate_hz: Control rate; the prediction step is its period.
        Q, R: Diagonal state and input weights; ``terminal_factor``: S = factor * Q.
        drag_compensation: Add the known drag at the reference velocity to the command.
        max_iter: OSQP iteration cap per step (a slow solve falls back instead of stalling).
    """

    horizon: int = 10
    rate_hz: float = 20.0
    Q: tuple[float, ...] = PAPER_Q
    R: tuple[float, ...] = PAPER_R
    terminal_factor: float = 10.0
    drag_compensation: bool = True
    max_iter: int = 1000

    def __post_init__(self) -> None:
        if isinstance(self.horizon, bool) or not isinstance(self.horizon, int) \
                or not 1 <= self.horizon <= 200:
            raise InvalidOptionError(f"MPC horizon must be 1-200 steps, got {self.horizon}")
        if not (np.isfinite(self.rate_hz) and 1.0 <= self.rate_hz <= 1000.0):
            raise InvalidOptionError(f"MPC rate must be 1-1000 Hz, got {self.rate_hz}")
        if len(self.Q) != N_STATE or len(self.R) != N_INPUT or min(self.R) <= 0 \
                or min(self.Q) < 0 or not self.terminal_factor >= 0:
            raise InvalidOptionError("MPC weights: Q needs 7 values >= 0, R 4 values > 0, "
                                     "terminal factor >= 0")


def prediction_matrices(A: FloatArray, B: FloatArray, N: int) -> tuple[FloatArray, FloatArray]:
    """Stacked prediction ``X = Phi x0 + Gamma U`` for x_1..x_N: Phi (7N, 7), Gamma (7N, 4N)."""
    n, m = B.shape
    Phi = np.zeros((N * n, n))
    Gamma = np.zeros((N * n, N * m))
    Ak = np.eye(n)
    powers = [np.eye(n)]
    for k in range(N):
        Ak = A @ Ak
        Phi[k * n:(k + 1) * n] = Ak
        powers.append(Ak)
    for k in range(N):
        for j in range(k + 1):
            Gamma[k * n:(k + 1) * n, j * m:(j + 1) * m] = powers[k - j] @ B
    return Phi, Gamma


def thrust_polyhedron(limits: ControlLimits) -> tuple[FloatArray, FloatArray]:
    """Rows G (rows, 3) and bounds h with ``G f <= h`` inscribed in the set of specific thrusts
    f (m/s^2) the vehicle can produce within its tilt and thrust limits."""
    tilt, tmax = limits.max_tilt_rad, limits.max_thrust_mps2
    rows, rhs = [], []
    scale = 1.0 / math.cos(math.pi / AZIMUTHS)
    for i in range(AZIMUTHS):
        az = 2 * math.pi * i / AZIMUTHS
        n = np.array([math.cos(az), math.sin(az)]) * scale
        # Cone side: r cos(tilt) - f_z sin(tilt) <= 0.
        rows.append([*(n * math.cos(tilt)), -math.sin(tilt)])
        rhs.append(0.0)
        for j in range(CHORDS):  # chords of the arc from the axis (phi = 0) to the cone side
            mid = tilt * (j + 0.5) / CHORDS
            rows.append([*(n * math.sin(mid)), math.cos(mid)])
            rhs.append(tmax * math.cos(0.5 * tilt / CHORDS))
    rows.append([0.0, 0.0, -1.0])
    rhs.append(-MIN_SPECIFIC_THRUST_MPS2)
    return np.array(rows), np.array(rhs)


class MPCController:
    """The paper's MPC on the flat model (see the module docstring)."""

    name = "mpc"

    def __init__(self, vehicle: Vehicle, config: MPCConfig | None = None) -> None:
        self.config = cfg = config or MPCConfig()
        self.vehicle = vehicle
        self.dt_s = 1.0 / cfg.rate_hz
        self.horizon_steps = N = cfg.horizon
        self.limits = ControlLimits.of(vehicle)
        A, B = flat_model(self.dt_s)
        self.Phi, self.Gamma = prediction_matrices(A, B, N)
        pos_rows = (np.arange(N)[:, None] * N_STATE + np.arange(3)[None, :]).ravel()
        self._Phi_pos, self._Gamma_pos = self.Phi[pos_rows], self.Gamma[pos_rows]
        q = np.tile(np.array(cfg.Q, float), N)
        q[-N_STATE:] *= cfg.terminal_factor
        r = np.tile(np.array(cfg.R, float), N)
        GtQ = self.Gamma.T * q[None, :]
        H = GtQ @ self.Gamma + np.diag(r)
        self._Hinv = np.linalg.inv(H)
        self._M1 = GtQ @ self.Phi  # f = M1 x0 - M2 rbar - diag(r) ubar
        self._M2 = GtQ
        self._r = r
        # Constraints: per step the thrust polyhedron on (u_a + d + g e_z), and the yaw rate.
        G, h = thrust_polyhedron(self.limits)
        rows_per = G.shape[0] + 1
        Ac = np.zeros((N * rows_per, N * N_INPUT))
        upper = np.zeros(N * rows_per)
        lower = np.full(N * rows_per, -np.inf)
        g_e = np.array([0.0, 0.0, GRAVITY_MPS2])
        ymax = self.limits.max_yaw_rate_rad_s
        for k in range(N):
            o, c = k * rows_per, k * N_INPUT
            Ac[o:o + G.shape[0], c:c + 3] = G
            upper[o:o + G.shape[0]] = h - G @ g_e
            Ac[o + G.shape[0], c + 3] = 1.0
            lower[o + G.shape[0]], upper[o + G.shape[0]] = -ymax, ymax
        self._G, self._rows_per = G, rows_per
        self._Ac, self._lower, self._upper0 = Ac, lower, upper
        import osqp  # here, not at the top: MPCConfig is read without loading OSQP and SciPy
        import scipy.sparse as sp

        self._solver = osqp.OSQP()
        self._solver.setup(sp.triu(sp.csc_matrix(2.0 * H)).tocsc(), np.zeros(N * N_INPUT),
                           sp.csc_matrix(Ac), lower, upper, verbose=False, warm_starting=True,
                           polishing=False, eps_abs=1e-6, eps_rel=1e-6, max_iter=cfg.max_iter)
        self._fallback_lqr = LQRController(vehicle, cfg.rate_hz,
                                           drag_compensation=cfg.drag_compensation)
        self.reset()

    def reset(self) -> None:
        """Forget the previous plan."""
        self._plan: FloatArray | None = None
        self.solver_calls = 0

    def _drag_terms(self, horizon: Horizon) -> FloatArray:
        """Per step, the acceleration added to the command for the drag, (N, 3)."""
        N = self.horizon_steps
        if not self.config.drag_compensation:
            return np.zeros((N, 3))
        return -drag_accel(self.vehicle, horizon.states[:N, 3:6])

    def control(self, state: FloatArray, ref: Reference, horizon: Horizon | None = None
                ) -> ControlOutput:
        """Command for the flat ``state`` (7,) given the reference ``horizon`` (N+1 samples)."""
        N = self.horizon_steps
        if horizon is None or horizon.states.shape[0] < N + 1:
            raise InvalidOptionError(f"the MPC needs a reference horizon of {N + 1} samples")
        rbar = horizon.states[1:N + 1].copy()
        # Yaw: the reference is continuous (unwrapped); move it to the turn nearest the state.
        rbar[:, 6] += 2 * math.pi * round((state[6] - horizon.states[0, 6]) / (2 * math.pi))
        ubar = horizon.inputs[:N].ravel()
        d = self._drag_terms(horizon)
        f = self._M1 @ state - self._M2 @ rbar.ravel() - self._r * ubar
        U = -(self._Hinv @ f)
        upper = self._upper0.copy()
        # The thrust rows of every step shift by the drag term: (N, rows) view of the bounds.
        upper.reshape(N, self._rows_per)[:, :self._G.shape[0]] -= d @ self._G.T
        fallback = False
        AU = self._Ac @ U
        if np.any(AU > upper + 1e-9) or np.any(AU < self._lower - 1e-9):
            solver = self._solver
            solver.update(q=2.0 * f, u=upper)
            if self._plan is not None:
                solver.warm_start(x=self._shifted_plan())
            res = solver.solve(raise_error=False)
            self.solver_calls += 1
            if res.info.status in ("solved", "solved inaccurate") and res.x is not None \
                    and np.all(np.isfinite(res.x)):
                U = np.asarray(res.x)
            else:
                fallback = True
                U = self._fallback_plan(state, ref)
        self._plan = U
        u0 = U[:N_INPUT]
        pred = (self._Phi_pos @ state + self._Gamma_pos @ U).reshape(N, 3)
        return ControlOutput(u0[:3] + d[0], float(ref.yaw_rad), float(u0[3]), pred,
                             rbar[:, :3], fallback)

    def _shifted_plan(self) -> FloatArray:
        """The previous plan one step on, its last input held."""
        assert self._plan is not None
        return np.concatenate([self._plan[N_INPUT:], self._plan[-N_INPUT:]])

    def _fallback_plan(self, state: FloatArray, ref: Reference) -> FloatArray:
        """The previous plan shifted by one step, or the LQR's input held over the horizon."""
        N = self.horizon_steps
        if self._plan is not None:
            return self._shifted_plan()
        out = self._fallback_lqr.control(state, ref)
        d0 = (-drag_accel(self.vehicle, ref.velocity_mps) if self.config.drag_compensation
              else np.zeros(3))
        u = np.concatenate([out.accel_des_mps2 - d0, [out.yaw_rate_ff_rad_s]])
        return np.tile(u, N)
