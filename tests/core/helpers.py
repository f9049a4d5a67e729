"""Track builders and an independent reference QP (the paper's full-coefficient form)."""

from __future__ import annotations

from math import factorial

import numpy as np

from trackdesigner.core.geometry.frames import null_space_basis, quat_from_euler_zyx
from trackdesigner.core.track.model import Gate, StartPose, Track


def curve_track(n: int, *, radius: float = 20.0, closed: bool = False, laps: int = 1,
                start: bool = False, name: str = "curve") -> Track:
    """Gates on a smooth closed curve, each facing along the curve (positive speeds)."""
    th = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    pos = np.stack([radius * np.cos(th), 0.6 * radius * np.sin(th),
                    3.0 + np.sin(2 * th)], axis=1)
    tan = np.stack([-radius * np.sin(th), 0.6 * radius * np.cos(th), 2 * np.cos(2 * th)],
                   axis=1)
    gates = tuple(
        Gate(tuple(p), tuple(quat_from_euler_zyx(np.arctan2(t[1], t[0]),
                                                 -np.arctan2(t[2], np.hypot(t[0], t[1])), 0.0)),
             1.5, 1.5, f"G{i + 1}")
        for i, (p, t) in enumerate(zip(pos, tan, strict=True)))
    st = None
    if start:
        back = np.array([tan[0][0], tan[0][1], 0.0])
        st = StartPose(tuple(pos[0] - 0.25 * radius * back / np.linalg.norm(back)), 0.0)
    return Track(name, gates, closed=closed, laps=laps, start=st)


def random_track(rng: np.random.Generator, n: int, *, step_m: float = 10.0,
                 start: bool = False) -> Track:
    """A random walk of gates, each roughly facing the next one."""
    pts = np.cumsum(rng.normal(size=(n, 3)) * [step_m, step_m, 0.2 * step_m], axis=0)
    pts[:, 2] += 5.0
    if pts[:, 2].min() < 0.0:  # a gate's centre is not below the ground: lift the walk
        pts[:, 2] += 1.0 - pts[:, 2].min()
    gates = []
    for i in range(n):
        d = pts[min(i + 1, n - 1)] - pts[max(i - 1, 0)]
        d = d / np.linalg.norm(d) + 0.3 * rng.normal(size=3)
        yaw, pitch = np.arctan2(d[1], d[0]), -np.arctan2(d[2], np.hypot(d[0], d[1]))
        roll = rng.uniform(-0.5, 0.5)
        gates.append(Gate(tuple(pts[i]), tuple(quat_from_euler_zyx(yaw, pitch, roll)),
                          rng.uniform(0.5, 2.0), rng.uniform(0.5, 2.0)))
    st = StartPose(tuple(pts[0] - [8.0, 0.0, 0.0]), 0.0) if start else None
    return Track("random", tuple(gates), start=st)


def _row(t: float, order: int, n: int) -> np.ndarray:
    return np.array([factorial(j) / factorial(j - order) * t ** (j - order) if j >= order else 0.0
                     for j in range(n)])


def reference_qp(track: Track, durations: np.ndarray, *, degree: int = 5, minimize: int = 4,
                 continuity: int = 2) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[int]]:
    """The paper's QP (eq. 4-12): coefficients of every segment and axis as variables.

    Returns the cost Hessian H (cost = x H x), the equality matrix A and vector b (A x = b),
    and the indices of the rows "speed along the gate axis" (for the positivity bound).
    """
    n = degree + 1
    S = durations.size
    N = S * 3 * n
    H = np.zeros((N, N))
    for s in range(S):
        q = np.zeros((n, n))
        for i in range(minimize, n):
            for j in range(minimize, n):
                p = i + j - 2 * minimize + 1
                q[i, j] = (factorial(i) / factorial(i - minimize) * factorial(j)
                           / factorial(j - minimize) * durations[s] ** p / p)
        for a in range(3):
            o = (s * 3 + a) * n
            H[o:o + n, o:o + n] = q
    rows, rhs, speed_rows = [], [], []

    def var(s: int, a: int) -> slice:
        return slice((s * 3 + a) * n, (s * 3 + a + 1) * n)

    pts = track.waypoint_positions()
    off = int(track.start is not None)
    for k in range(S + 1):
        s, t = (k, 0.0) if k < S else (S - 1, float(durations[-1]))
        for a in range(3):
            r = np.zeros(N)
            r[var(s, a)] = _row(t, 0, n)
            rows.append(r)
            rhs.append(pts[k][a])
        if k < off:
            for order in range(1, continuity + 1):
                for a in range(3):
                    r = np.zeros(N)
                    r[var(s, a)] = _row(t, order, n)
                    rows.append(r)
                    rhs.append(0.0)
            continue
        axis = track.gates[track.passages[k - off]].axis
        for nv in null_space_basis(axis):
            r = np.zeros(N)
            for a in range(3):
                r[var(s, a)] = nv[a] * _row(t, 1, n)
            rows.append(r)
            rhs.append(0.0)
        r = np.zeros(N)
        for a in range(3):
            r[var(s, a)] = axis[a] * _row(t, 1, n)
        speed_rows.append(r)
    for s in range(S - 1):
        for order in range(continuity + 1):
            for a in range(3):
                r = np.zeros(N)
                r[var(s, a)] = _row(float(durations[s]), order, n)
                r[var(s + 1, a)] -= _row(0.0, order, n)
                rows.append(r)
                rhs.append(0.0)
    return H, np.array(rows), np.array(rhs), speed_rows  # type: ignore[return-value]


def dense_kkt_cost(H: np.ndarray, A: np.ndarray, b: np.ndarray) -> tuple[float, np.ndarray]:
    """Minimum of x H x subject to A x = b by a dense KKT solve."""
    N, m = H.shape[0], A.shape[0]
    K = np.block([[2 * H, A.T], [A, np.zeros((m, m))]])
    sol = np.linalg.solve(K, np.concatenate([np.zeros(N), b]))
    x = sol[:N]
    return float(x @ H @ x), x


def vertical_loop_track(radius: float = 3.0, centre_z: float = 6.0, points: int = 8) -> Track:
    """A vertical loop in the x-z plane: sphere waypoints (0.3 m) on a circle of ``radius``
    around (0, 0, centre_z), entered and left along +x at the bottom, from rest 11 m before
    it. Flown at 8 m/s the thrust turns through horizontal to straight down at the top."""
    bottom = centre_z - radius
    pts = [(-8.0, 0.0, bottom), (-3.0, 0.0, bottom)]
    for k in range(1, points):
        th = 2 * np.pi * k / points
        pts.append((radius * np.sin(th), 0.0, centre_z - radius * np.cos(th)))
    pts += [(3.0, 0.0, bottom), (9.0, 0.0, bottom)]
    gates = tuple(Gate(tuple(p), shape="sphere", radius_m=0.3, name=f"W{i}")
                  for i, p in enumerate(pts))
    return Track("loop", gates, start=StartPose((-14.0, 0.0, bottom), 0.0))
