"""Neighbour lists of a robot team: the sensing graph of Section II as compressed rows (CSR).

Every per-robot sum of the project (the collision terms of (13), the consensus sums of
(19)–(20), the QP's pair rows) runs over the robots within the sensing radius, a handful
per robot.  They are found here in time linear in N at constant density, in compiled
code: robots are sorted into square cells no smaller than the radius (a counting sort),
and each robot looks at its own and the eight surrounding cells only.  Small teams
(N ≤ SMALL_TEAM) take all pairs, which is cheaper there.

Rows are sorted by neighbour index, so any sum over a row adds its terms in the same order
whichever way the row was found.  A robot whose position is not finite has no neighbours
and is nobody's neighbour.

Kernels called from Python fill arrays the caller allocated and return numbers only: Numba
boxes a returned array through a Python call, where a pending Ctrl-C surfaces as a
SystemError instead of KeyboardInterrupt.

`VerletLists` keeps lists built for radius r + skin and hands them out again while no robot
has moved more than skin/2 since they were built: no pair outside them can then have come
within r (each of the two robots moved less than skin/2), so filtering a row by the current
distance gives exactly the fresh list.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

SMALL_TEAM = 64


@dataclass(frozen=True)
class Neighbours:
    """Compressed rows: robot i's neighbours are cols[start[i]:start[i + 1]], ascending."""

    start: NDArray[np.int64]
    cols: NDArray[np.int64]
    _padded: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def N(self) -> int:
        return len(self.start) - 1

    @property
    def degree(self) -> NDArray[np.int64]:
        return np.diff(self.start)

    @property
    def K(self) -> int:
        """Slots of the padded layout: the largest degree rounded up to a power of two (≥ 1),
        so that consumers with fixed per-robot slots change layout rarely."""
        most = int(self.degree.max(initial=0))
        return 1 if most <= 1 else 1 << (most - 1).bit_length()

    @property
    def index(self) -> NDArray[np.int64]:
        """Padded (N, K) layout, −1 in empty slots."""
        if "index" not in self._padded:
            index = np.full((self.N, self.K), -1, np.int64)
            _padded(self.start, self.cols, index)
            self._padded["index"] = index
        return self._padded["index"]


def neighbour_lists(positions: ArrayLike, radius: float, inclusive: bool = False) -> Neighbours:
    """Robots strictly within `radius` of each robot (≤ radius with inclusive=True), itself excluded."""
    x = np.ascontiguousarray(positions, dtype=float)
    if x.ndim != 2 or x.shape[1] != 2:
        raise ValueError(f"positions: expected shape (N, 2), got {x.shape}")
    r = float(radius)
    if not (r > 0 and math.isfinite(r)):
        raise ValueError(f"radius = {radius!r}: must be a positive finite distance")
    start = np.zeros(len(x) + 1, np.int64)
    cols = np.empty(16 * len(x) + 16, np.int64)
    while True:  # the kernels fill start and cols and return the number of entries (more than room: retry)
        n = _all_pairs(x, r, inclusive, start, cols) if len(x) <= SMALL_TEAM else _grid_pairs(x, r, inclusive,
                                                                                               start, cols)
        if n <= len(cols):
            return Neighbours(start, cols[:n])
        cols = np.empty(n, np.int64)


@njit(cache=True)
def _close(x, i, j, r2, inclusive):
    d2 = (x[i, 0] - x[j, 0]) ** 2 + (x[i, 1] - x[j, 1]) ** 2
    return d2 <= r2 if inclusive else d2 < r2


@njit(cache=True)
def _finite_rows(x):
    ok = np.empty(x.shape[0], np.bool_)
    for i in range(x.shape[0]):
        ok[i] = np.isfinite(x[i, 0]) and np.isfinite(x[i, 1])
    return ok


@njit(cache=True)
def _all_pairs(x, r, inclusive, start, cols):
    """CSR lists by testing every pair (small teams), into start and cols; returns the count."""
    N = x.shape[0]
    ok = _finite_rows(x)
    r2 = r * r
    n = 0
    start[0] = 0
    for i in range(N):
        if ok[i]:
            for j in range(N):
                if j != i and ok[j] and _close(x, i, j, r2, inclusive):
                    if n < len(cols):
                        cols[n] = j
                    n += 1
        start[i + 1] = n
    return n


@njit(cache=True)
def _grid(x, ok, cell, max_cells):
    """Counting sort of the finite rows into square cells of side ≥ cell (enlarged until there
    are at most max_cells).  Returns (cell, ox, oy, nx, ny, cell_start, items, cell_of)."""
    N = x.shape[0]
    ox, oy, mx, my = np.inf, np.inf, -np.inf, -np.inf
    for i in range(N):
        if ok[i]:
            ox, oy = min(ox, x[i, 0]), min(oy, x[i, 1])
            mx, my = max(mx, x[i, 0]), max(my, x[i, 1])
    if ox > mx:  # no finite row
        ox = oy = mx = my = 0.0
    while True:
        nx, ny = int((mx - ox) / cell) + 1, int((my - oy) / cell) + 1
        if nx * ny <= max_cells:
            break
        cell *= 2.0
    cell_of = np.full(N, -1, np.int64)
    cell_start = np.zeros(nx * ny + 1, np.int64)
    for i in range(N):
        if ok[i]:
            cx = min(int((x[i, 0] - ox) / cell), nx - 1)
            cy = min(int((x[i, 1] - oy) / cell), ny - 1)
            cell_of[i] = cx + nx * cy
            cell_start[cell_of[i] + 1] += 1
    for c in range(nx * ny):
        cell_start[c + 1] += cell_start[c]
    fill = cell_start[:-1].copy()
    items = np.empty(cell_start[nx * ny], np.int64)
    for i in range(N):  # ascending i within each cell
        c = cell_of[i]
        if c >= 0:
            items[fill[c]] = i
            fill[c] += 1
    return cell, ox, oy, nx, ny, cell_start, items, cell_of


@njit(cache=True)
def _sorted_rows(N, I, J, n, start, cols):
    """CSR rows from the n unordered pairs (I[k], J[k]) (each pair once), into start and cols
    (room for 2n): both directions, rows sorted by insertion (they are short), so every
    row's order is ascending."""
    start[:] = 0
    for k in range(n):
        start[I[k] + 1] += 1
        start[J[k] + 1] += 1
    for i in range(N):
        start[i + 1] += start[i]
    fill = start[:-1].copy()
    for k in range(n):
        cols[fill[I[k]]] = J[k]
        fill[I[k]] += 1
        cols[fill[J[k]]] = I[k]
        fill[J[k]] += 1
    for i in range(N):
        for a in range(start[i] + 1, start[i + 1]):
            v = cols[a]
            b = a - 1
            while b >= start[i] and cols[b] > v:
                cols[b + 1] = cols[b]
                b -= 1
            cols[b + 1] = v


@njit(cache=True)
def _half_stencil_pairs(xs, items, nx, ny, cell_start, r2, inclusive, I, J):
    """Every pair within r once, from the lower of its two cells over the half stencil (own
    cell, east, north-west, north, north-east), on the coordinates xs in cell order.  Stores
    up to len(I) pairs and returns how many there are (the caller retries with more room)."""
    cap, n = len(I), 0
    for cy in range(ny):
        for cx in range(nx):
            c = cx + nx * cy
            for st in range(5):  # explicit offsets: a loop over a tuple of pairs is slow in Numba
                gx = cx + (0 if st == 0 or st == 3 else (-1 if st == 2 else 1))
                gy = cy + (0 if st < 2 else 1)
                if gx < 0 or gx >= nx or gy >= ny:
                    continue
                g = gx + nx * gy
                for a in range(cell_start[c], cell_start[c + 1]):
                    for b in range(a + 1 if g == c else cell_start[g], cell_start[g + 1]):
                        d2 = (xs[a, 0] - xs[b, 0]) ** 2 + (xs[a, 1] - xs[b, 1]) ** 2
                        if (d2 <= r2) if inclusive else (d2 < r2):
                            if n < cap:
                                I[n], J[n] = items[a], items[b]
                            n += 1
    return n


@njit(cache=True)
def _grid_pairs(x, r, inclusive, start, cols):
    """CSR lists from a cell grid of side ≥ r, each pair tested once (linear in N at constant
    density), into start and cols; returns the number of entries (not stored if more than room)."""
    N = x.shape[0]
    ok = _finite_rows(x)
    # cells a hair wider than r: a pair at distance r (rounded) never lands two cells apart
    cell, ox, oy, nx, ny, cell_start, items, cell_of = _grid(x, ok, r * (1.0 + 1e-9), 4 * N + 64)
    xs = np.empty((len(items), 2))
    for k in range(len(items)):
        xs[k, 0], xs[k, 1] = x[items[k], 0], x[items[k], 1]
    cap = 8 * N + 16
    while True:
        I, J = np.empty(cap, np.int64), np.empty(cap, np.int64)
        n = _half_stencil_pairs(xs, items, nx, ny, cell_start, r * r, inclusive, I, J)
        if n <= cap:
            if 2 * n <= len(cols):
                _sorted_rows(N, I, J, n, start, cols)
            return 2 * n
        cap = n


@njit(cache=True)
def _padded(start, cols, index):
    for i in range(start.shape[0] - 1):
        for k in range(start[i + 1] - start[i]):
            index[i, k] = cols[start[i] + k]


@njit(cache=True)
def nearest_all_pairs(x):
    """Distance from each robot to the nearest other one over all pairs (any values: a
    non-finite row gives whatever min() makes of NaN, as the loop always did)."""
    N = x.shape[0]
    nearest = np.full(N, np.inf)
    for i in range(N):
        for j in range(i + 1, N):
            d = np.sqrt((x[i, 0] - x[j, 0]) ** 2 + (x[i, 1] - x[j, 1]) ** 2)
            nearest[i] = min(nearest[i], d)
            nearest[j] = min(nearest[j], d)
    return nearest


@njit(cache=True)
def nearest_distances(x):
    """Distance from each robot to the nearest other one (inf for a lone robot), for finite x.

    Every distance is sqrt((x_i − x_j)² + (y_i − y_j)²), the same expression as an all-pairs
    loop, so the result is the same number.  Small teams: all pairs.  Larger ones: a cell grid
    of about two robots per cell, searched in rings of cells around the robot's own; after
    ring r every robot not yet seen is at least r cell sides away, so the search stops as
    soon as the nearest found is that close."""
    N = x.shape[0]
    if N <= SMALL_TEAM:
        return nearest_all_pairs(x)
    nearest = np.full(N, np.inf)
    ok = np.ones(N, np.bool_)
    lo0, lo1, hi0, hi1 = x[:, 0].min(), x[:, 1].min(), x[:, 0].max(), x[:, 1].max()
    span = max(hi0 - lo0, hi1 - lo1)
    area = max((hi0 - lo0) * (hi1 - lo1), span * span / N)
    cell = max(np.sqrt(2.0 * area / N), 1e-300)
    cell, ox, oy, nx, ny, cell_start, items, cell_of = _grid(x, ok, cell, 4 * N + 64)
    for i in range(N):
        cx, cy = cell_of[i] % nx, cell_of[i] // nx
        best = np.inf
        ring = 0
        while ring <= max(nx, ny):
            for gy in range(max(cy - ring, 0), min(cy + ring + 1, ny)):
                step = 1 if abs(gy - cy) == ring else 2 * ring
                gx = max(cx - ring, 0) if step == 1 else cx - ring
                while gx <= min(cx + ring, nx - 1):
                    if gx >= 0:
                        g = gx + nx * gy
                        for k in range(cell_start[g], cell_start[g + 1]):
                            j = items[k]
                            if j != i:
                                best = min(best, np.sqrt((x[i, 0] - x[j, 0]) ** 2 + (x[i, 1] - x[j, 1]) ** 2))
                    gx += step
            if best <= ring * cell:
                break
            ring += 1
        nearest[i] = best
    return nearest


@njit(cache=True)
def _max_displacement2(x, anchor):
    m = 0.0
    for i in range(x.shape[0]):
        m = max(m, (x[i, 0] - anchor[i, 0]) ** 2 + (x[i, 1] - anchor[i, 1]) ** 2)
    return m


class VerletLists:
    """Lists within radius + skin, rebuilt only when some robot moved more than skin/2
    since the last build (see the module docstring).  Consumers filter rows by the current
    distance; ``builds`` counts the rebuilds."""

    def __init__(self, radius: float, skin: float, inclusive: bool = False):
        if not (radius > 0 and skin > 0 and math.isfinite(radius + skin)):
            raise ValueError(f"radius = {radius!r}, skin = {skin!r}: must be positive finite distances")
        self.radius, self.skin, self.inclusive = float(radius), float(skin), inclusive
        self._state: Optional[tuple[NDArray[np.float64], Neighbours]] = None
        self.builds = 0

    def lists(self, x: NDArray[np.float64]) -> Neighbours:
        """Candidate lists valid for positions x (finite, shape (N, 2))."""
        state = self._state  # one read: another thread may replace it, never half of it
        if state is not None and len(state[0]) == len(x) and \
                _max_displacement2(x, state[0]) < (0.5 * self.skin) ** 2:
            return state[1]
        nb = neighbour_lists(x, self.radius + self.skin, self.inclusive)
        self._state = (np.array(x, dtype=float), nb)
        self.builds += 1
        return nb
