"""Iterative learning control across laps: a feed-forward correction of the reference,
learned from the previous lap's tracking error (the seed paper's next step).

World frame z-up, SI units. On a closed track flown for several laps the same gate-to-gate
segment comes round once per lap. The controllers track the corrected reference
``p_d + delta`` (its velocity and acceleration corrected by delta's derivatives), and after a
lap the correction of every segment is updated from that segment's error in the lap just
flown (P-type ILC with a Q filter; Bristow, Tharayil and Alleyne, "A survey of iterative
learning control", IEEE Control Systems 2006)::

    delta_{j+1}(s) = Q[ delta_j + gain * e_j ](s + lead),    e_j = p_d - p_measured

at the same normalised time ``s`` in the segment (durations may differ between laps). Its
parts, with their defaults (:class:`ILCConfig`):

* ``gain`` 0.7: the learning rate (how much of the last error the next lap takes on; 1 would
  cancel a perfectly repeated error at once and amplify whatever does not repeat);
* ``Q``: a zero-phase Butterworth low-pass (``scipy.signal.butter`` + ``filtfilt``, order 2,
  cutoff ``cutoff_hz`` 2 Hz) over each lap's sequence: it keeps the learning to what repeats
  (noise and gusts do not) and to the frequencies the closed loop passes, which keeps the
  iteration from diverging at high frequency;
* ``lead``: the error is read ``lead_steps`` (1) controller periods later, the loop's delay;
* the correction is bounded to ``max_correction_m`` per axis.

The segment from the start to the first gate, and the first lap's segment into the first gate
again (a different path), learn nothing. Pure numerics: the simulator calls
:meth:`LapLearner.record` every control period and :meth:`LapLearner.corrections` at each
lap's last passage.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from trackdesigner.core.errors import InvalidOptionError
from trackdesigner.core.geometry.types import FloatArray


@dataclass(frozen=True)
class ILCConfig:
    """The learning's settings (see the module docstring)."""

    gain: float = 0.7
    cutoff_hz: float = 2.0
    lead_steps: int = 1
    max_correction_m: float = 1.0

    def __post_init__(self) -> None:
        if not (isinstance(self.gain, int | float) and 0.0 < self.gain <= 1.5):
            raise InvalidOptionError(f"ILC gain must be in (0, 1.5], got {self.gain!r}")
        if not (isinstance(self.cutoff_hz, int | float) and math.isfinite(self.cutoff_hz)
                and self.cutoff_hz > 0):
            raise InvalidOptionError(f"ILC cutoff must be a positive frequency, got "
                                     f"{self.cutoff_hz!r}")
        if isinstance(self.lead_steps, bool) or not isinstance(self.lead_steps, int) \
                or not 0 <= self.lead_steps <= 20:
            raise InvalidOptionError(f"ILC lead must be 0-20 steps, got {self.lead_steps!r}")
        if not (isinstance(self.max_correction_m, int | float) and self.max_correction_m > 0):
            raise InvalidOptionError("ILC max_correction_m must be positive")


class LapLearner:
    """The learned correction over one flight's outer steps.

    Args:
        times_s: The outer steps' times (K,), s (the controller's grid).
        passage_times_s: The reference's passage times (P_total,), s, in flight order.
        passages_per_lap: Passages in one lap (P).
        dt_s: The controller period, s.
        config: The learning's settings.
    """

    def __init__(self, times_s: FloatArray, passage_times_s: FloatArray, passages_per_lap: int,
                 dt_s: float, config: ILCConfig | None = None) -> None:
        self.config = config or ILCConfig()
        self.dt_s = dt_s
        t = np.asarray(times_s, dtype=float)
        g = np.asarray(passage_times_s, dtype=float)
        self.P = passages_per_lap
        self.laps = g.size // max(1, passages_per_lap)
        starts = np.concatenate(([0.0], g))  # segment i: [starts[i], starts[i + 1]]
        seg = np.searchsorted(g, t, side="left")  # segment of each step (P_total: after)
        self.segment = seg
        lo = starts[np.minimum(seg, g.size)]
        hi = np.where(seg < g.size, g[np.minimum(seg, g.size - 1)], np.inf)
        span = np.where(np.isfinite(hi), hi - lo, 1.0)
        self.phase = np.where(np.isfinite(hi), (t - lo) / np.maximum(span, 1e-12), 0.0)
        self.passage_times_s = g
        self.delta = np.zeros((t.size, 3))  # the correction in use at each step
        self.error = np.full((t.size, 3), np.nan)  # p_d - measured, as recorded
        self.lap_done = 0  # laps whose learning is done

    def record(self, k: int, error_m: FloatArray) -> None:
        """The tracking error ``p_d - measured`` (3,) at outer step ``k``."""
        if 0 <= k < self.error.shape[0]:
            self.error[k] = error_m

    def due(self, t_s: float) -> bool:
        """Whether the lap after the next learning is due: ``t_s`` reached the last passage
        of lap ``lap_done`` (and a lap follows it)."""
        j = self.lap_done
        if j + 1 >= self.laps:
            return False
        return t_s >= self.passage_times_s[(j + 1) * self.P - 1]

    def next_due_step(self, dt_s: float) -> int | None:
        """The first outer step ``k`` at which :meth:`due` holds for ``t = k dt_s`` (a
        simulator flying several periods at once stops there to learn); None when no
        learning is left."""
        j = self.lap_done
        if j + 1 >= self.laps:
            return None
        t_due = float(self.passage_times_s[(j + 1) * self.P - 1])
        k = max(0, math.ceil(t_due / dt_s))
        while k > 0 and self.due((k - 1) * dt_s):
            k -= 1
        while not self.due(k * dt_s):
            k += 1
        return k

    def corrections(self) -> tuple[np.ndarray, FloatArray]:
        """Learn from lap ``lap_done`` for the next: the outer steps whose correction changed
        (indices) and their new corrections (n, 3). Advances ``lap_done``.

        The lap is filtered as one sequence (a correction with a step at a gate would ask
        for a spike of acceleration there) and mapped onto every lap ahead by the continuous
        coordinate segment + phase (the MPC's horizon looks past the next switch; the laps
        after the next are learned again in turn); over each lap's first segment the
        correction blends from the one just before it (continuity at every switch)."""
        j, P, cfg = self.lap_done, self.P, self.config
        self.lap_done += 1
        from scipy.signal import butter, filtfilt  # here: importing the module loads no SciPy

        coord = self.segment + self.phase  # continuous along the flight
        first_src = max(1, j * P)  # the start's own segment teaches nothing
        src = np.flatnonzero((self.segment >= first_src) & (self.segment < (j + 1) * P))
        dst = np.flatnonzero((self.segment >= (j + 1) * P) & (self.segment < (j + 2) * P))
        if src.size < 8 or dst.size == 0 or np.isnan(self.error[src]).any():
            return np.zeros(0, dtype=int), np.zeros((0, 3))
        lead = cfg.lead_steps
        err = self.error[src]
        err = np.concatenate([err[lead:], np.repeat(err[-1:], lead, axis=0)])
        learned = self.delta[src] + cfg.gain * err
        b, a = butter(2, min(cfg.cutoff_hz * 2.0 * self.dt_s, 0.99))
        learned = filtfilt(b, a, learned, axis=0, padlen=min(9, src.size - 1))
        learned = np.clip(learned, -cfg.max_correction_m, cfg.max_correction_m)
        dst = np.flatnonzero((self.segment >= (j + 1) * P) & (self.segment < self.laps * P))
        ahead = (self.segment[dst] - (j + 1) * P) // P  # 0: the next lap
        u_dst = coord[dst] - P * (ahead + 1)
        new = np.column_stack([np.interp(u_dst, coord[src], learned[:, c]) for c in range(3)])
        # Each lap's first segment blends from the correction just before it (the one in use
        # at the switch, for the next lap; the new one of the lap before, for the others):
        # without it the horizon would see a step at every lap's start.
        for m in range(int(ahead.max()) + 1 if ahead.size else 0):
            first = np.flatnonzero(self.segment[dst] == (j + 1 + m) * P)
            if first.size == 0:
                continue
            prev = dst[first[0]] - 1
            if m == 0:
                before = self.delta[prev] if prev >= 0 else np.zeros(3)
            else:
                before = new[first[0] - 1]
            w = self.phase[dst[first]][:, None]
            new[first] = (1.0 - w) * before[None, :] + w * new[first]
        self.delta[dst] = new
        return dst, new

    def derivatives(self) -> tuple[FloatArray, FloatArray]:
        """The correction's velocity and acceleration (K, 3) by central differences on the
        outer grid (the reference's feed-forward moves with its position)."""
        dv: FloatArray = np.asarray(np.gradient(self.delta, self.dt_s, axis=0))
        da: FloatArray = np.asarray(np.gradient(dv, self.dt_s, axis=0))
        return dv, da


def lap_windows_s(passage_times_s: FloatArray, passages_per_lap: int, end_s: float
                  ) -> list[tuple[float, float]]:
    """Each lap's time window on the reference, s: lap 0 from the start to its last passage,
    lap j from lap j-1's last passage to its own (the last lap's ends at ``end_s`` if no
    passage of it is left)."""
    g = np.asarray(passage_times_s, dtype=float)
    P = max(1, passages_per_lap)
    laps = max(1, g.size // P)
    out, t0 = [], 0.0
    for j in range(laps):
        i = (j + 1) * P - 1
        t1 = float(g[i]) if i < g.size else end_s
        out.append((t0, t1))
        t0 = t1
    return out
