"""Periodic Verlet lists built from a cell list, and the persistent contact state.

The list is a half list in CSR form: for particle i, the partners j > i are
nbr[start[i]:start[i+1]], with the periodic image shift[k] so that the pair
vector is x[j] - x[i] + shift[k]. Positions are wrapped into the box only at a
rebuild and then drift unwrapped; the stored shift stays the minimum image as
long as no particle has moved more than skin/2 (the rebuild criterion) and
the list cutoff is below half the box (checked by the Scene).

Building is O(N) with a cell list of cells no smaller than the list cutoff,
when the box holds at least 3 cells per side and N is large enough for cells
to pay; otherwise all pairs are tested (O(N^2), cheaper for a few particles
and the only choice when cells would alias their periodic images).

Per-pair contact state (the tangential spring and the Hertz stiffness kn of
the current contact, set from its approach speed u_in; kn = 0 means "not in
contact") lives in arrays aligned with nbr and is carried over to the new
list at each rebuild.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

#: below this many particles the all-pairs build is used
MIN_PARTICLES_FOR_CELLS = 64


@njit(cache=True)
def cell_grid(Lx, Ly, cell_min, n):
    """Cells per side (ncx, ncy) of a periodic grid with cells no smaller than
    cell_min, and no more than 4 n + 16 cells in all.

    The cap keeps memory proportional to the number of particles whatever
    the box and D (a tiny D in a large box would otherwise ask for billions
    of empty cells); fewer, larger cells are still correct, only slower.
    """
    ncx = max(1, int(Lx / cell_min))
    ncy = max(1, int(Ly / cell_min))
    limit = 4 * n + 16
    if ncx * ncy > limit:
        scale = math.sqrt(limit / (ncx * ncy))
        ncx = max(1, int(ncx * scale))
        ncy = max(1, int(ncy * scale))
    return ncx, ncy


@njit(cache=True)
def wrap_positions(x, Lx, Ly):
    """Wrap (N, 2) positions into [0, Lx) x [0, Ly) in place."""
    for i in range(x.shape[0]):
        x[i, 0] -= Lx * math.floor(x[i, 0] / Lx)
        x[i, 1] -= Ly * math.floor(x[i, 1] / Ly)
        # floor can leave exactly L for tiny negative inputs
        if x[i, 0] >= Lx:
            x[i, 0] -= Lx
        if x[i, 1] >= Ly:
            x[i, 1] -= Ly


@njit(inline="always", cache=True)
def _image(d, L, half_L):
    """Shift s of the minimum image of a coordinate difference d in (-L, L)
    (both positions wrapped): d + s lies in [-L/2, L/2).

    A comparison, not -L floor(d/L + 1/2): the same shift for every pair
    within the list cutoff (< L/2; the two can differ only for a pair at
    half the box, which is never listed). The zero shift is -0.0, the value
    the floor formula gave, so lists stay bitwise those of engine 0.2.0.
    """
    if d >= half_L:
        return -L
    if d < -half_L:
        return L
    return -0.0


@njit(inline="always", cache=True)
def _listed(dx, dy, Lx, Ly, rc2):
    """(listed, sx, sy): whether a pair with coordinate differences dx, dy
    (wrapped positions) is within the list cutoff, and its image shift.

    Scalars in, scalars out, on purpose: an inlined numba function that takes
    arrays increfs and decrefs each of them at every call (atomic operations
    numba does not prune), which made the O(N^2) build of a small scene a
    large share of its run; with scalars it is a small one (measured:
    docs/numerics.md, "The list build, mended").
    """
    sx = _image(dx, Lx, 0.5 * Lx)
    dx += sx
    dx2 = dx * dx
    if dx2 >= rc2:  # then dx^2 + dy^2 >= rc2 too: the y half is not needed
        return False, sx, 0.0
    sy = _image(dy, Ly, 0.5 * Ly)
    dy += sy
    return dx2 + dy * dy < rc2, sx, sy


@njit(cache=True)
def build_verlet(x, Lx, Ly, rc, start, nbr, shift):
    """Fill the half list for wrapped positions x (N, 2) and cutoff rc.

    start has N + 1 entries; nbr (M,) and shift (M, 2) are preallocated with
    capacity M. Returns the number of pairs needed: if it exceeds M nothing
    useful was written past M and the caller must grow the arrays and retry.
    """
    n = x.shape[0]
    capacity = nbr.shape[0]
    rc2 = rc * rc
    ncx, ncy = cell_grid(Lx, Ly, rc, n)
    count = 0
    if ncx < 3 or ncy < 3 or n < MIN_PARTICLES_FOR_CELLS:
        for i in range(n):
            start[i] = count
            xi = x[i, 0]
            yi = x[i, 1]
            for j in range(i + 1, n):
                listed, sx, sy = _listed(x[j, 0] - xi, x[j, 1] - yi, Lx, Ly, rc2)
                if listed:
                    if count < capacity:
                        nbr[count] = j
                        shift[count, 0] = sx
                        shift[count, 1] = sy
                    count += 1
        start[n] = count
        return count
    # cell list: head[c] is the first particle of cell c, nxt[i] the next one
    head = np.full(ncx * ncy, -1, np.int64)
    nxt = np.empty(n, np.int64)
    cell_of = np.empty(n, np.int64)
    for i in range(n):
        cx = min(int(x[i, 0] / Lx * ncx), ncx - 1)
        cy = min(int(x[i, 1] / Ly * ncy), ncy - 1)
        c = cx + ncx * cy
        cell_of[i] = c
        nxt[i] = head[c]
        head[c] = i
    for i in range(n):
        start[i] = count
        xi = x[i, 0]
        yi = x[i, 1]
        c = cell_of[i]
        cx = c % ncx
        cy = c // ncx
        for oy in range(-1, 2):
            for ox in range(-1, 2):
                cc = (cx + ox) % ncx + ncx * ((cy + oy) % ncy)
                j = head[cc]
                while j >= 0:
                    if j > i:
                        listed, sx, sy = _listed(x[j, 0] - xi, x[j, 1] - yi, Lx, Ly, rc2)
                        if listed:
                            if count < capacity:
                                nbr[count] = j
                                shift[count, 0] = sx
                                shift[count, 1] = sy
                            count += 1
                    j = nxt[j]
    start[len(start) - 1] = count
    return count


@njit(cache=True)
def carry_contacts(old_start, old_nbr, old_spring, old_kn, start, nbr, spring, kn):
    """Copy contact state of pairs present in both lists (old -> new).

    Pairs absent from the old list start with no contact (kn = 0).
    Segments are short (a handful of partners), so a linear search is cheap.
    """
    n = len(start) - 1
    for i in range(n):
        a0 = old_start[i]
        a1 = old_start[i + 1]
        for k in range(start[i], start[i + 1]):
            spring[k] = 0.0
            kn[k] = 0.0
            j = nbr[k]
            for q in range(a0, a1):
                if old_nbr[q] == j:
                    spring[k] = old_spring[q]
                    kn[k] = old_kn[q]
                    break


@njit(cache=True)
def rebuild_list(x, Lx, Ly, rc, start, nbr, shift, spring, kn, n_pairs):
    """Wrap x, rebuild the half list in place and carry the contact state.

    Returns the new number of pairs, or -need when the arrays (capacity M =
    nbr.shape[0]) are too small: then the old list and contact state are
    restored untouched (x stays wrapped, which changes no pair vector since
    the shifts are recomputed at the next build) and the caller must grow the
    arrays (VerletList.grow) and call again.
    """
    old_start = start.copy()
    old_nbr = nbr[:n_pairs].copy()
    old_shift = shift[:n_pairs].copy()
    old_spring = spring[:n_pairs].copy()
    old_kn = kn[:n_pairs].copy()
    wrap_positions(x, Lx, Ly)
    need = build_verlet(x, Lx, Ly, rc, start, nbr, shift)
    if need > nbr.shape[0]:
        start[:] = old_start
        nbr[:n_pairs] = old_nbr
        shift[:n_pairs] = old_shift
        return -need
    carry_contacts(old_start, old_nbr, old_spring, old_kn, start, nbr, spring, kn)
    return need


class VerletList:
    """Owner of the list arrays (Python side); the kernel rebuilds in place."""

    def __init__(self, n_particles: int, capacity: int | None = None):
        """capacity: pairs to make room for (default 8 a particle; grown on demand)."""
        self.start = np.zeros(n_particles + 1, np.int64)
        cap = max(16, 8 * n_particles if capacity is None else capacity)
        self.nbr = np.zeros(cap, np.int64)
        self.shift = np.zeros((cap, 2))
        self.spring = np.zeros(cap)
        self.kn = np.zeros(cap)
        self.n_pairs = 0

    def grow(self, need: int) -> None:
        """Enlarge capacity to hold at least need pairs, keeping current pairs."""
        cap = int(need * 1.5) + 16
        for name, shape in (
            ("nbr", (cap,)),
            ("shift", (cap, 2)),
            ("spring", (cap,)),
            ("kn", (cap,)),
        ):
            old = getattr(self, name)
            new = np.zeros(shape, old.dtype)
            new[: self.n_pairs] = old[: self.n_pairs]
            setattr(self, name, new)

    def rebuild(self, x: np.ndarray, Lx: float, Ly: float, rc: float) -> None:
        """Wrap x in place and rebuild, growing the arrays as needed."""
        while True:
            got = rebuild_list(
                x, Lx, Ly, rc, self.start, self.nbr, self.shift, self.spring, self.kn, self.n_pairs
            )
            if got >= 0:
                self.n_pairs = got
                return
            self.grow(-got)
