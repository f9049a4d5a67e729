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
as linear inequalities that are an *inscribed* polyhedron of the set the vehicle can produce
(every command the MPC accepts is within the vehicle's limits); the yaw rate is boxed.

* A vehicle with a tilt limit (up to 90 deg; a limit between 90 deg and pi is treated as
  90 deg, the largest convex cone inside it): the set {tilt <= max tilt, |f| <= max thrust,
  f_z >= f_min} (f_min: the rotors' floor plus the loops' headroom, ``ControlLimits.of``).
  For ``AZIMUTHS`` directions n_i in the horizontal plane the radial part
  ``r_i = n_i . f_xy / cos(pi / AZIMUTHS)`` (>= |f_xy| for the nearest n_i) must lie in the
  (r, f_z) polygon inscribed in the cone-and-sphere section (``CHORDS`` chords of the thrust
  sphere). It gives away at most 1 - cos(pi/8) = 7.6 % of the tilt range.
* A vehicle without a tilt limit (``max_tilt_rad`` = pi: it may fly inverted): the ball
  ``|f| <= max thrust`` in every direction, downward included, as the tangent planes of the
  92 directions of an icosahedron with its edges split in three (``BALL_SUBDIVISIONS``), moved
  in until the polyhedron's farthest vertex is on the sphere (it gives away at most 2.8 % of
  the thrust, along the planes' normals: a race line planned to 95 % of the thrust above
  gravity asks for 96.6 % of the cpc's maximum, and the 42 directions of two splits, 93.4 %,
  cut it: the MPC tracked the Split-S race line at 0.14 m RMSE instead of 0.06 m); and a
  lower bound linearised along the reference thrust direction, ``n_ref,k . f_k >= f_min``
  per step with ``n_ref,k`` the direction of the horizon's reference ``a_ref,k + d_k + g e_z``
  (keeps the thrust defined without forbidding any attitude; the only rows whose
  coefficients change with the step).

Per step only vectors change (and, without a tilt limit, the N lower-bound rows): OSQP's linear
term and the bounds (which carry the drag compensation). If the unconstrained optimum satisfies
the bounds it *is* the constrained one (no OSQP call); otherwise OSQP solves, warm-started with
the previous plan shifted by one step. A failed solve falls back to the previous plan's next
input (then to the LQR) and is counted. The command carries the reference jerk (with the rate
of the drag compensation) as its jerk feed-forward; the acceleration handed on is the one at the
period's start, ``u_0 + d_0 - jerk dt / 2``, so that over the period the ramp averages the
planned (zero-order-hold) ``u_0 + d_0``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from trackdesigner.core.control.base import ControlLimits, ControlOutput, Horizon, Reference
from trackdesigner.core.control.flat_model import (
    N_INPUT,
    N_STATE,
    drag_accel,
    drag_accel_rate,
    flat_model,
)
from trackdesigner.core.control.lqr import PAPER_Q, PAPER_R, LQRController
from trackdesigner.core.control.observer import (
    DisturbanceObserver,
    ObserverConfig,
    modelled_lag_s,
)
from trackdesigner.core.errors import InvalidOptionError
from trackdesigner.core.geometry.types import FloatArray
from trackdesigner.core.vehicle.inner import acceleration_lag_s, feedforward_lag_s
from trackdesigner.core.vehicle.params import GRAVITY_MPS2, Vehicle

AZIMUTHS = 8
CHORDS = 2
MIN_SPECIFIC_THRUST_MPS2 = 0.5  # keep the thrust direction defined
BALL_SUBDIVISIONS = 3  # the icosahedron's edges split in 3: 92 directions (97.2 % inscribed)


MAX_HORIZON_STEPS = 200  # the longest prediction an MPCConfig accepts
RATE_RANGE_HZ = (1.0, 1000.0)  # the MPC rates an MPCConfig accepts


@dataclass(frozen=True)
class MPCConfig:
    """MPC settings (the paper's: N = 10 at 20 Hz, Q, R, S = 10 Q).

    Attributes:
        horizon: Prediction steps N.
        rate_hz: Control rate; the prediction step is its period.
        Q, R: Diagonal state and input weights; ``terminal_factor``: S = factor * Q.
        drag_compensation: Add the known drag at the reference velocity to the command.
        disturbance_observer: Estimate the unmodelled acceleration (:mod:`observer`) and
            predict with it (offset-free MPC: it enters every step's offset like the drag
            compensation); False: the paper's MPC.
        observer: The observer's noise model.
        lag_compensation: For inner loops without the body-rate feed-forward (e.g. an
            attitude interface such as crazyflow's), whose acceleration follows a command with
            the attitude loop's lag (:func:`~trackdesigner.core.vehicle.inner.acceleration_lag_s`:
            0.128 s horizontally for the cf21B_500, 0.018 s for the racer): send, per world
            axis, the plan's acceleration that lag ahead (interpolated between its steps; the
            observer predicts through the same lag). False (default; our inner loop feeds the
            jerk's body rates forward): the command is the plan's first input and the observer
            predicts through :func:`~trackdesigner.core.vehicle.inner.feedforward_lag_s` (the
            rate loop's and the motors' lag): with no lag model it takes the cf21B_500's lag
            for a disturbance and crashes the lsy 2025/26 race line at gate 1 (RMSE 0.12 m),
            with the attitude loop's 0.128 s at gate 2 (0.14 m); with this one it flies it
            clean (0.07 m).
        max_iter: OSQP iteration cap per step (a slow solve falls back instead of stalling).
            4000: a cold solve against the 92-plane thrust ball for a reference 40 m off
            needs about 2000 (25 ms); a warm one a few tens.
    """

    horizon: int = 10
    rate_hz: float = 20.0
    Q: tuple[float, ...] = PAPER_Q
    R: tuple[float, ...] = PAPER_R
    terminal_factor: float = 10.0
    drag_compensation: bool = True
    max_iter: int = 4000
    disturbance_observer: bool = True
    observer: ObserverConfig = field(default_factory=ObserverConfig)
    lag_compensation: bool = False

    def __post_init__(self) -> None:
        if isinstance(self.horizon, bool) or not isinstance(self.horizon, int) \
                or not 1 <= self.horizon <= MAX_HORIZON_STEPS:
            raise InvalidOptionError(f"MPC horizon must be 1-{MAX_HORIZON_STEPS} steps, got "
                                     f"{self.horizon}")
        lo, hi = RATE_RANGE_HZ
        if not (np.isfinite(self.rate_hz) and lo <= self.rate_hz <= hi):
            raise InvalidOptionError(f"MPC rate must be {lo:g}-{hi:g} Hz, got {self.rate_hz}")
        if len(self.Q) != N_STATE or len(self.R) != N_INPUT or min(self.R) <= 0 \
                or min(self.Q) < 0 or not self.terminal_factor >= 0:
            raise InvalidOptionError("MPC weights: Q needs 7 values >= 0, R 4 values > 0, "
                                     "terminal factor >= 0")


RACE_MPC = MPCConfig(horizon=25, rate_hz=50.0)
"""The MPC for race lines: the paper's 0.5 s horizon at 50 Hz. A race line asks for 95 % of the
thrust from the first instant (the Split-S's thrust rises 20 m/s^2 in 60 ms off the start):
held for a 50 ms period, the paper's 20 Hz command starts it a period late, and with 5 % of
the thrust left the lag is never made up. On the Split-S race line (CPC task, cpc): 0.059 m
RMSE (0.21 m max) at 20 Hz with 10 steps, 0.031 m (0.13 m max) at 50 Hz with 25; 10 steps
at 50 Hz see only 0.2 s ahead and track worse."""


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
    f (m/s^2) the vehicle can produce within its tilt and thrust limits: the tilt cone (with
    ``f_z`` at least ``MIN_SPECIFIC_THRUST_MPS2`` and the limits' ``thrust_floor_mps2``) where
    the vehicle has a tilt limit, else the thrust
    ball (:func:`ball_polyhedron`; the lower bound is then per step, along the reference)."""
    if not limits.tilt_limited:
        return ball_polyhedron(limits.max_thrust_mps2)
    tilt, tmax = min(limits.max_tilt_rad, 0.5 * math.pi), limits.max_thrust_mps2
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
    rhs.append(-max(MIN_SPECIFIC_THRUST_MPS2, limits.thrust_floor_mps2))
    return np.array(rows), np.array(rhs)


def sphere_directions(subdivisions: int = BALL_SUBDIVISIONS) -> FloatArray:
    """Unit directions (M, 3) of an icosahedron whose edges are split in ``subdivisions``
    (1: its 12 vertices, 2: 42, 3: 92), evenly spread over the sphere, +-e_z among them."""
    t = (1.0 + math.sqrt(5.0)) / 2.0
    base = np.array([[0, 1, t], [0, -1, t], [0, 1, -t], [0, -1, -t], [1, t, 0], [-1, t, 0],
                     [1, -t, 0], [-1, -t, 0], [t, 0, 1], [-t, 0, 1], [t, 0, -1], [-t, 0, -1]],
                    dtype=float)
    # rotate so that a vertex is +e_z (thrust straight up and down are directions)
    top = base[0] / np.linalg.norm(base[0])
    c, s = top[2], top[1]
    rot = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    verts = base / np.linalg.norm(base, axis=1, keepdims=True) @ rot
    d2 = np.einsum("ia,ja->ij", verts, verts)
    edge = d2[0][d2[0] < 1 - 1e-9].max()  # cosine between neighbouring vertices
    pts = list(verts)
    n = subdivisions
    for i in range(12):
        for j in range(i + 1, 12):
            if abs(d2[i, j] - edge) > 1e-9:
                continue
            pts += [(verts[i] * (n - k) + verts[j] * k) / n for k in range(1, n)]
            for m in range(j + 1, 12):  # interior points of the face (i, j, m)
                if abs(d2[i, m] - edge) < 1e-9 and abs(d2[j, m] - edge) < 1e-9:
                    pts += [(verts[i] * (n - a - b) + verts[j] * a + verts[m] * b) / n
                            for a in range(1, n) for b in range(1, n - a)]
    out = np.array(pts)
    out /= np.linalg.norm(out, axis=1, keepdims=True)
    return out


def ball_polyhedron(max_thrust_mps2: float, subdivisions: int = BALL_SUBDIVISIONS
                    ) -> tuple[FloatArray, FloatArray]:
    """``G f <= h`` inscribed in the ball ``|f| <= max_thrust_mps2``: the planes with unit
    normals :func:`sphere_directions`, all at the distance that puts the polyhedron's
    farthest vertex on the sphere. (By polar duality the vertices of {n_i . f <= 1} are
    ``m / d`` for the faces ``m . x = d`` of the convex hull of the n_i.)"""
    from scipy.spatial import ConvexHull  # here: reading the module loads no SciPy

    G = sphere_directions(subdivisions)
    inner = float(np.min(-ConvexHull(G).equations[:, 3]))  # 1 / (farthest vertex at h = 1)
    return G, np.full(G.shape[0], max_thrust_mps2 * inner)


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
        # Constraints: per step the thrust polyhedron on (u_a + d + g e_z), without a tilt
        # limit the lower bound along the reference thrust direction, and the yaw rate.
        G, h = thrust_polyhedron(self.limits)
        self._GT, self._h = np.ascontiguousarray(G.T), h
        self._ball = not self.limits.tilt_limited
        n_g = G.shape[0]
        rows_per = n_g + 1 + int(self._ball)
        Ac = np.zeros((N * rows_per, N * N_INPUT))
        upper = np.zeros(N * rows_per)
        lower = np.full(N * rows_per, -np.inf)
        g_e = np.array([0.0, 0.0, GRAVITY_MPS2])
        ymax = self.limits.max_yaw_rate_rad_s
        for k in range(N):
            o, c = k * rows_per, k * N_INPUT
            Ac[o:o + n_g, c:c + 3] = G
            upper[o:o + n_g] = h - G @ g_e
            Ac[o + n_g, c + 3] = 1.0
            lower[o + n_g], upper[o + n_g] = -ymax, ymax
            if self._ball:  # n_ref . u >= f_min - n_ref . (g e_z + d), n_ref set per step
                Ac[o + n_g + 1, c:c + 3] = 1.0 / math.sqrt(3.0)  # placeholder, nonzero
                upper[o + n_g + 1] = np.inf
        self._G, self._rows_per, self._n_g = G, rows_per, n_g
        self._Ac, self._lower0, self._upper0 = Ac, lower, upper
        import osqp  # here, not at the top: MPCConfig is read without loading OSQP and SciPy
        import scipy.sparse as sp

        A_sparse = sp.csc_matrix(Ac)
        A_sparse.sort_indices()
        if self._ball:  # where the lower-bound rows' coefficients sit in the CSC data
            idx = []
            for k in range(N):
                row = k * rows_per + n_g + 1
                for j in range(3):
                    col = k * N_INPUT + j
                    lo, hi = A_sparse.indptr[col], A_sparse.indptr[col + 1]
                    idx.append(lo + int(np.searchsorted(A_sparse.indices[lo:hi], row)))
            self._ax_idx = np.array(idx, dtype=np.int64)
        self._solver = osqp.OSQP()
        self._solver.setup(sp.triu(sp.csc_matrix(2.0 * H)).tocsc(), np.zeros(N * N_INPUT),
                           A_sparse, lower, upper, verbose=False, warm_starting=True,
                           polishing=False, eps_abs=1e-6, eps_rel=1e-6, max_iter=cfg.max_iter)
        self._fallback_lqr = LQRController(vehicle, cfg.rate_hz,
                                           drag_compensation=cfg.drag_compensation,
                                           disturbance_observer=False)
        lag = acceleration_lag_s(vehicle) if cfg.lag_compensation else feedforward_lag_s(vehicle)
        self.lead_steps = np.array(lag) / self.dt_s if cfg.lag_compensation else np.zeros(3)
        """Per world axis, how many steps ahead the command reads the plan's acceleration."""
        self.observer = (DisturbanceObserver(self.dt_s, cfg.observer,
                                             modelled_lag_s(lag, self.dt_s))
                         if cfg.disturbance_observer else None)
        self.reset()

    def reset(self) -> None:
        """Forget the previous plan and the disturbance estimate."""
        self._plan: FloatArray | None = None
        self.solver_calls = 0
        if self.observer is not None:
            self.observer.reset()

    def _drag_terms(self, horizon: Horizon) -> FloatArray:
        """Per step, the acceleration added to the command for the drag, (N, 3)."""
        N = self.horizon_steps
        if not self.config.drag_compensation:
            return np.zeros((N, 3))
        return -drag_accel(self.vehicle, horizon.states[:N, 3:6])

    def _reference_directions(self, horizon: Horizon, d: FloatArray) -> FloatArray:
        """Per step, the unit direction of the reference thrust ``a_ref + d + g e_z``, (N, 3)
        (e_z where it vanishes)."""
        N = self.horizon_steps
        f = horizon.inputs[:N, :3] + d
        f[:, 2] += GRAVITY_MPS2
        norm = np.linalg.norm(f, axis=1, keepdims=True)
        tiny = norm[:, 0] < 1e-6
        f[tiny] = [0.0, 0.0, 1.0]
        norm[tiny] = 1.0
        out: FloatArray = f / norm
        return out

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
        d = self._drag_terms(horizon)  # per step, what the command adds to the net accel
        d_hat = (self.observer.update(state[:3], state[3:6]) if self.observer is not None
                 else None)
        if d_hat is not None:
            d = d - d_hat[None, :]
        f = self._M1 @ state - self._M2 @ rbar.ravel() - self._r * ubar
        U = -(self._Hinv @ f)
        ng, rp = self._n_g, self._rows_per
        n_ref = self._reference_directions(horizon, d) if self._ball else None
        # Whether the unconstrained optimum keeps every bound, per step and cheaply (the
        # dense rows are only filled in for OSQP): G f_k <= h for the specific thrust
        # f_k = u_k + d_k + g e_z, |psi_rate| <= max and, without a tilt limit, the lower
        # bound n_ref,k . f_k >= f_min.
        Uk = U.reshape(N, N_INPUT)
        F = Uk[:, :3] + d
        F[:, 2] += GRAVITY_MPS2
        ymax = self.limits.max_yaw_rate_rad_s
        violated = bool(np.any(F @ self._GT > self._h + 1e-9)
                        or np.any(np.abs(Uk[:, 3]) > ymax + 1e-9))
        if n_ref is not None and not violated:
            violated = bool(np.any(np.einsum("ka,ka->k", n_ref, F)
                                   < MIN_SPECIFIC_THRUST_MPS2 - 1e-9))
        fallback = False
        if violated:
            upper = self._upper0.copy()
            lower = self._lower0
            # The thrust rows of every step shift by the drag term: (N, rows) view.
            upper.reshape(N, rp)[:, :ng] -= d @ self._G.T
            if n_ref is not None:
                rows = np.arange(N) * rp + ng + 1
                cols = np.arange(N)[:, None] * N_INPUT + np.arange(3)[None, :]
                self._Ac[rows[:, None], cols] = n_ref
                lower = lower.copy()
                lower[rows] = (MIN_SPECIFIC_THRUST_MPS2 - n_ref[:, 2] * GRAVITY_MPS2
                               - np.einsum("ka,ka->k", n_ref, d))
            solver = self._solver
            if n_ref is not None:
                solver.update(q=2.0 * f, l=lower, u=upper, Ax=n_ref.ravel(),
                              Ax_idx=self._ax_idx)
            else:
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
        jerk = np.array(ref.jerk_mps3, dtype=float)
        if self.config.drag_compensation:
            jerk -= drag_accel_rate(self.vehicle, ref.velocity_mps, ref.accel_mps2)
        accel = u0[:3] + d[0] - 0.5 * self.dt_s * jerk  # the ramp averages u0 + d0
        sent = u0[:3]
        if np.any(self.lead_steps > 0):
            # The plan's acceleration (with its drag terms) the lag ahead, per axis: linear
            # between steps, the horizon's last step held.
            plan = U.reshape(N, N_INPUT)[:, :3] + d
            s = np.minimum(self.lead_steps, N - 1)
            k0 = np.floor(s).astype(int)
            k1 = np.minimum(k0 + 1, N - 1)
            w = s - k0
            axes = np.arange(3)
            led = (1.0 - w) * plan[k0, axes] + w * plan[k1, axes]
            accel = accel + (led - (u0[:3] + d[0]))
            sent = led - d[0]
        if self.observer is not None and d_hat is not None:
            self.observer.commanded(sent - d_hat)
        return ControlOutput(accel, float(ref.yaw_rad), float(u0[3]), pred, rbar[:, :3],
                             fallback, jerk_ff_mps3=jerk)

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
