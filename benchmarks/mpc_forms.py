"""Condensed against sparse MPC form: OSQP solve time on the same constrained problems.

Usage: ``python benchmarks/mpc_forms.py [--quick]``.

Problems are taken from a real flight: the racer on the built-in track at 11 m/s with the MPC
(paper set-up, N = 10 at 20 Hz, and N = 20 at 100 Hz); at every step the flat state and the
reference horizon are recorded, and both forms are solved by OSQP (same tolerances, warm
started from the previous step's solution) over the whole flight:

* condensed: the 4N inputs are the variables, dense Hessian ``Gamma' Q Gamma + R`` (what
  ``core/mpc.py`` uses);
* sparse: states and inputs (11N variables), the dynamics as equality rows, block-diagonal
  Hessian.

Printed: the median and 99th-percentile OSQP solve time (``res.info.solve_time``, excluding
Python overhead) of each form, and the largest difference in the first input (they solve the
same QP).
"""

from __future__ import annotations

import sys

import numpy as np
import osqp
import scipy.sparse as sp
from common import start  # benchmarks/common.py

from trackdesigner.core.control.flat_model import flat_model
from trackdesigner.core.control.mpc import MPCConfig, MPCController, thrust_polyhedron
from trackdesigner.core.planning.pipeline import TimingSpec, plan_trajectory
from trackdesigner.core.sim.simulation import Simulation
from trackdesigner.core.vehicle.params import GRAVITY_MPS2, get_vehicle
from trackdesigner.io.builtin import default_track


class Recorder(MPCController):
    """The MPC, recording each step's state and horizon."""

    def control(self, state, ref, horizon=None):  # type: ignore[no-untyped-def]
        self.log.append((state.copy(), horizon.states.copy(), horizon.inputs.copy()))
        return super().control(state, ref, horizon)


def sparse_problem(mpc: MPCController) -> tuple:
    cfg, N, n, m = mpc.config, mpc.horizon_steps, 7, 4
    A, B = flat_model(mpc.dt_s)
    q = np.tile(np.array(cfg.Q, float), N)
    q[-n:] *= cfg.terminal_factor
    r = np.tile(np.array(cfg.R, float), N)
    P = sp.diags(np.concatenate([2 * r, 2 * q])).tocsc()
    rows_dyn = sp.lil_matrix((N * n, N * (m + n)))
    for k in range(N):
        rows_dyn[k * n:(k + 1) * n, N * m + k * n:N * m + (k + 1) * n] = np.eye(n)
        rows_dyn[k * n:(k + 1) * n, k * m:(k + 1) * m] = -B
        if k:
            rows_dyn[k * n:(k + 1) * n, N * m + (k - 1) * n:N * m + k * n] = -A
    G, h = thrust_polyhedron(mpc.limits)
    rows_in = sp.lil_matrix((N * (G.shape[0] + 1), N * (m + n)))
    upper = np.zeros(rows_in.shape[0])
    lower = np.full(rows_in.shape[0], -np.inf)
    for k in range(N):
        o = k * (G.shape[0] + 1)
        rows_in[o:o + G.shape[0], k * m:k * m + 3] = G
        upper[o:o + G.shape[0]] = h - G @ np.array([0, 0, GRAVITY_MPS2])
        rows_in[o + G.shape[0], k * m + 3] = 1.0
        lower[o + G.shape[0]] = -mpc.limits.max_yaw_rate_rad_s
        upper[o + G.shape[0]] = mpc.limits.max_yaw_rate_rad_s
    Ac = sp.vstack([rows_dyn, rows_in]).tocsc()
    return P, q, r, A, Ac, lower, upper, G


def main() -> int:
    args, _ = start(__doc__, "every fifth recorded step", json_output=False)
    track, racer = default_track(), get_vehicle("racer")
    traj = plan_trajectory(track, timing=TimingSpec(speed_mps=11.0)).trajectory
    print(f"{'set-up':<16} | {'condensed p50/p99 us':>21} | {'sparse p50/p99 us':>18} | "
          f"{'|du0| max':>9}")
    for cfg in (MPCConfig(horizon=10, rate_hz=20.0), MPCConfig(horizon=20, rate_hz=100.0)):
        rec = Recorder(racer, cfg)
        rec.log = []
        Simulation(track, traj, racer, rec).run()
        log = rec.log[:: 5 if args.quick else 1]
        N, n, m = cfg.horizon, 7, 4
        mpc = MPCController(racer, cfg)
        P, q, r, A, Ac, lo, hi, _ = sparse_problem(mpc)
        dense = osqp.OSQP()
        dense.setup(sp.triu(sp.csc_matrix(2 * (mpc.Gamma.T * np.tile(q, 1)[None, :]
                                               @ mpc.Gamma + np.diag(r)))).tocsc(),
                    np.zeros(N * m), sp.csc_matrix(mpc._Ac), mpc._lower, mpc._upper0,
                    verbose=False, eps_abs=1e-6, eps_rel=1e-6, polishing=False)
        sparse = osqp.OSQP()
        l_all = np.concatenate([np.zeros(N * n), lo])
        u_all = np.concatenate([np.zeros(N * n), hi])
        sparse.setup(P, np.zeros(N * (m + n)), Ac, l_all, u_all, verbose=False,
                     eps_abs=1e-6, eps_rel=1e-6, polishing=False)
        td, ts, du = [], [], []
        for state, hs, hu in log:
            rbar = hs[1:N + 1].copy()
            ubar = hu[:N].ravel()
            f = mpc._M1 @ state - mpc._M2 @ rbar.ravel() - mpc._r * ubar
            dense.update(q=2 * f)
            rd = dense.solve(raise_error=False)
            qs = np.concatenate([-2 * r * ubar, -2 * q * rbar.ravel()])
            beq = np.zeros(N * n)
            beq[:n] = A @ state
            sparse.update(q=qs, l=np.concatenate([beq, lo]), u=np.concatenate([beq, hi]))
            rs = sparse.solve(raise_error=False)
            td.append(rd.info.solve_time * 1e6)
            ts.append(rs.info.solve_time * 1e6)
            du.append(np.abs(rd.x[:m] - rs.x[:m]).max())
        name = f"N={N} @ {cfg.rate_hz:g} Hz"
        print(f"{name:<16} | {np.median(td):>9.1f} / {np.percentile(td, 99):>9.1f} | "
              f"{np.median(ts):>7.1f} / {np.percentile(ts, 99):>8.1f} | {max(du):>9.2e}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
