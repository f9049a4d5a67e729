"""A guide through clutter: the shortest free path between two points on an occupancy grid,
for a segment the clearance repair cannot clear by bending (a waypoint on the other storey of
a two-storey arena, reached only through a hole in the floor).

The grid covers the flight volume (the arena, or the track's bounds) in cubic cells; a cell is
free when its centre keeps ``clearance_m`` from the ground, the walls, every gate frame and
every obstacle (the clearance check's own bodies, :func:`~.clearance.static_clearance`). The
shortest path between the cells of the two points along the free cells' 6-neighbour graph is
found by Dijkstra's algorithm (scipy.sparse.csgraph), then shortened by line of sight: a
point is dropped while the straight line from the last kept point to the next one stays in
free cells. The result is a polyline (N, 3) in world metres; the repair asks the segment's
pieces to follow it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph

from trackdesigner.core.geometry.types import FloatArray
from trackdesigner.core.planning.clearance import (
    ClearanceConfig,
    flight_volume,
    static_clearance,
)
from trackdesigner.core.track.model import Track

MAX_CELLS = 400_000  # the grid's cells at most (the cell grows to fit)


@dataclass(frozen=True, eq=False)
class Grid:
    """Free cells of the flight volume: ``origin`` (3,) is the first cell's centre, ``cell_m``
    the edge, ``free`` a boolean array of shape ``shape``."""

    origin: FloatArray
    cell_m: float
    free: np.ndarray

    @property
    def shape(self) -> tuple[int, int, int]:
        s = self.free.shape
        return int(s[0]), int(s[1]), int(s[2])

    def index(self, p: FloatArray) -> tuple[int, int, int]:
        k = np.clip(np.round((p - self.origin) / self.cell_m).astype(int), 0,
                    np.array(self.shape) - 1)
        return int(k[0]), int(k[1]), int(k[2])

    def centre(self, ijk: np.ndarray) -> FloatArray:
        out: FloatArray = self.origin + ijk * self.cell_m
        return out

    def is_free(self, points: FloatArray) -> np.ndarray:
        k = np.round((points - self.origin) / self.cell_m).astype(int)
        inside = np.all((k >= 0) & (k < np.array(self.shape)), axis=1)
        out = np.zeros(points.shape[0], dtype=bool)
        kk = k[inside]
        out[inside] = self.free[kk[:, 0], kk[:, 1], kk[:, 2]]
        return out


def occupancy(track: Track, config: ClearanceConfig, clearance_m: float,
              cell_m: float = 0.25) -> Grid:
    """The free cells of ``track``'s flight volume at ``cell_m`` (grown to keep at most
    ``MAX_CELLS``): those whose centre keeps ``clearance_m`` from every body of the clearance
    check (:func:`~.clearance.static_clearance` with ``config``'s frame depth)."""
    lower, upper = flight_volume(track)
    lower = lower.copy()
    lower[2] = max(lower[2], 0.0)
    extent = np.maximum(upper - lower, cell_m)
    cell = max(cell_m, float(np.prod(extent) / MAX_CELLS) ** (1.0 / 3.0))
    shape = np.maximum(1, np.floor(extent / cell).astype(int))
    origin = lower + 0.5 * (extent - (shape - 1) * cell)
    ii = np.stack(np.meshgrid(*(np.arange(n) for n in shape), indexing="ij"), axis=-1)
    pts = origin + ii.reshape(-1, 3) * cell
    free = (static_clearance(track, pts, config) >= clearance_m).reshape(tuple(shape))
    return Grid(origin, cell, free)


def guide_path(grid: Grid, a: FloatArray, b: FloatArray) -> FloatArray | None:
    """The shortest free polyline from ``a`` to ``b`` (both (3,), world metres), shortened by
    line of sight, shape (N, 3) with ``a`` first and ``b`` last; None when no free path
    joins them. The cells of ``a`` and ``b`` count as free (a gate's centre sits inside its
    own frame's margin)."""
    free = grid.free.copy()
    ia, ib = grid.index(a), grid.index(b)
    free[ia] = free[ib] = True
    shape = grid.shape
    ids = np.full(shape, -1)
    ids[free] = np.arange(int(free.sum()))
    rows, cols = [], []
    for axis in range(3):
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[axis], hi[axis] = slice(0, -1), slice(1, None)
        both = free[tuple(lo)] & free[tuple(hi)]
        rows.append(ids[tuple(lo)][both])
        cols.append(ids[tuple(hi)][both])
    r, c = np.concatenate(rows), np.concatenate(cols)
    n = int(free.sum())
    graph = sp.coo_matrix((np.full(r.size, grid.cell_m), (r, c)), shape=(n, n)).tocsr()
    src, dst = int(ids[ia]), int(ids[ib])
    dist, pred = csgraph.dijkstra(graph, directed=False, indices=src,
                                  return_predecessors=True)
    if not math.isfinite(float(dist[dst])):
        return None
    chain = [dst]
    while chain[-1] != src:
        chain.append(int(pred[chain[-1]]))
    cells = np.argwhere(free)  # row k: the cell of id k (ids are in this order)
    pts = grid.centre(cells[np.array(chain[::-1])].astype(float))
    pts[0], pts[-1] = a, b
    return _shortcut(grid, pts)


def _shortcut(grid: Grid, pts: FloatArray) -> FloatArray:
    """Drop points while the straight line past them stays in free cells."""
    keep = [0]
    i = 0
    while i < len(pts) - 1:
        j = len(pts) - 1
        while j > i + 1:
            n = max(2, math.ceil(float(np.linalg.norm(pts[j] - pts[i])) / (0.5 * grid.cell_m)))
            f = np.linspace(0.0, 1.0, n)[1:-1, None]
            line = pts[i] + f * (pts[j] - pts[i])
            if grid.is_free(line).all():
                break
            j -= 1
        keep.append(j)
        i = j
    out: FloatArray = pts[keep]
    return out
