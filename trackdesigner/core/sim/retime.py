"""Moving a flight onto a new trajectory mid-flight, without a jump of the reference.

The designer re-plans on every gizmo move while the drone keeps flying; :func:`retime` makes a
fresh :class:`Simulation` of the new trajectory continue an old one's flight (state, race so
far) from the new trajectory's point closest to where the old reference was, blending the
reference over ``blend_s``. :func:`same_course` tells whether such a continuation makes sense
at all (same gates in the same order, laps, open/closed).

Units: seconds, metres (world frame, z up), radians.
"""

from __future__ import annotations

import numpy as np

from trackdesigner.core.geometry.types import FloatArray
from trackdesigner.core.planning.trajectory import Trajectory
from trackdesigner.core.sim.simulation import Simulation
from trackdesigner.core.track.model import Track

BLEND_S = 0.5  # the reference blends from the old to the new trajectory over this time
SEARCH_SAMPLES = 400


def closest_time(traj: Trajectory, point: FloatArray, t_lo: float, t_hi: float,
                 samples: int = SEARCH_SAMPLES) -> float:
    """The time in [t_lo, t_hi] (s) of ``traj``'s point closest to ``point`` (world m):
    a dense search, refined by Newton steps on d/dt |p(t) - point|^2 = 0."""
    t = np.linspace(t_lo, t_hi, samples)
    d = np.linalg.norm(traj.evaluate(t) - point, axis=1)
    best = float(t[int(np.argmin(d))])
    for _ in range(4):
        p, v, a = traj.evaluate_up_to(best, 2)
        e = np.ravel(p) - point
        v, a = np.ravel(v), np.ravel(a)
        curv = float(v @ v + e @ a)
        if curv <= 1e-12:
            break
        best = float(np.clip(best - float(e @ v) / curv, t_lo, t_hi))
    return best


def retime(old: Simulation, new: Simulation, blend_s: float = BLEND_S) -> None:
    """Make ``new`` (a fresh simulation of another trajectory, same controller period) continue
    ``old``'s flight WITHOUT a jump of the reference; ``old`` is not modified.

    Choice: keep flying, do not re-plan from the current state. The new trajectory starts at
    the time ``t_new`` of its point closest to the current reference point, searched within
    the current segment and its neighbours (the gates passed stay passed, no rewinding to a
    lap's crossing point). A re-plan from the drone's state would change the designed
    trajectory itself (what the user edits); the re-timing leaves it as designed. Where the
    edited gate is close ahead the closest point can still be far, so the reference (position,
    velocity, acceleration and its jerk, yaw) is blended smoothly from the old one to the new
    one over ``blend_s``: at the switch it equals the reference the old flight would have used next
    (continuous, also across a chain of quick switches), after ``blend_s`` it is the new
    trajectory.

    Three clocks (s): the new simulation's grid ``k dt`` (the rows of its reference), the new
    trajectory's time (row ``j`` is it at ``t_new + (j - k) dt``, no rounding of ``t_new`` to
    the grid: ``new.reference_offset_s = t_new - k dt``, ``new.plan_time_s``) and the flight's
    clock ``new.t``, which runs on from ``old.t`` (the time flown: the race state, gates passed
    and passage times, is carried over on it). The old trajectory's time is
    ``old.plan_time_s``, not ``old.t``.
    """
    dt = new.controller.dt_s
    old_traj, new_traj = old.traj, new.traj
    k_old = old.k
    q = old.reference_rows(k_old, 1)[0][0]
    t_old = old.plan_time_s  # on the old trajectory's time axis (not the flight's clock)
    if t_old >= old_traj.duration_s:
        t_new = new_traj.duration_s + (t_old - old_traj.duration_s)
    else:
        starts = new_traj.segment_starts_s  # segments, not pieces (a repair adds pieces)
        n_seg = starts.size
        ends = np.append(starts[1:], new_traj.duration_s)
        s = int(np.searchsorted(old_traj.segment_starts_s, t_old, side="right") - 1)
        s = min(max(s, 0), n_seg - 1)
        lo, hi = starts[max(s - 1, 0)], ends[min(s + 1, n_seg - 1)]
        t_new = closest_time(new_traj, q, float(lo), float(hi))
    k_new = min(int(np.floor(t_new / dt + 1e-9)), new.n_outer_max - 1)
    k_new = max(k_new, 0)
    offset = t_new - k_new * dt
    times = new.outer_times_s + offset
    p, v, a, psi, rate = (x.copy() for x in new.sampler.sample(times))
    jerk = new.sampler.sample_jerk(times)
    nb = max(1, round(blend_s / dt))
    count = min(nb, p.shape[0] - k_new)
    op, ov, oa, opsi, orate = old.reference_rows(k_old, count)
    ojerk = old.reference_jerk_rows(k_old, count)
    turn = 2.0 * np.pi * np.round((opsi[0] - psi[k_new]) / (2.0 * np.pi))
    psi += turn  # the same heading, not one turn apart (unwrapped yaws of two trajectories)
    u = np.arange(count) / nb
    w = (u * u * (3.0 - 2.0 * u))[:, None]  # smoothstep: 0 at the switch
    w_rate = (6.0 * u * (1.0 - u) / (nb * dt))[:, None]  # dw/dt
    sl = slice(k_new, k_new + count)
    # the jerk of the blended acceleration (before a is overwritten)
    jerk[sl] = (1.0 - w) * ojerk + w * jerk[sl] + w_rate * (a[sl] - oa)
    for new_arr, old_arr in ((p, op), (v, ov), (a, oa)):
        new_arr[sl] = (1.0 - w) * old_arr + w * new_arr[sl]
    psi[sl] = (1.0 - w[:, 0]) * opsi + w[:, 0] * psi[sl]
    rate[sl] = (1.0 - w[:, 0]) * orate + w[:, 0] * rate[sl]
    new.set_reference(p, v, a, psi, rate, jerk, time_offset_s=offset)
    new.continue_from(old, k_new)


def same_course(old: Track, new: Track) -> bool:
    """True if a flight of ``old`` can continue on ``new``: the same gates (by name) in the
    same order, the same laps and open/closed; otherwise it can only start over. Gates renamed
    by their place (a reorder renumbers "G5", "G6") are told apart by where they are: a gate of
    ``new`` standing exactly where another gate of ``old`` stood, and not where its own
    predecessor stood, means the gates were reordered."""
    if not (len(old.gates) == len(new.gates) and old.laps == new.laps
            and old.closed == new.closed
            and [g.name for g in old.gates] == [g.name for g in new.gates]):
        return False
    poses = {(g.position, g.quaternion_wxyz): i for i, g in enumerate(old.gates)}
    for i, g in enumerate(new.gates):
        j = poses.get((g.position, g.quaternion_wxyz))
        if j is not None and j != i and (old.gates[i].position, old.gates[i].quaternion_wxyz) \
                != (g.position, g.quaternion_wxyz):
            return False
    return True
