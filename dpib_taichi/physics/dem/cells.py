"""Binning cells of the DEM: their linear order (which is also the beads' memory order), the
counting sort of beads into cells with its exclusive scan, and the periodic nearest image.

Cells. The box is cut into grid = max(1, floor(L / reach)) cells per axis, reach = d_max +
LIST_MARGIN d_min (constants.cell_reach: the farthest two slow beads can be apart and be
listed), the axis of most cells halved while there are more than the cell capacity; inv_h =
grid / L. A bead at x is in the cell cc = clamp(floor(x inv_h), 0, grid - 1), so every pair a
list needs lies in the 27 cells around the owner's, unless a fast bead's allowance reaches
farther (lists.py: the search takes the cells within the farthest reach, cell_span).

Periodic sides (only in a DEM built with periodic=True; nothing of this is compiled otherwise).
The axes named at configure() (x and/or y) have no faces: a pair vector takes the nearest
image, d <- d - L round(d/L) (nearest_image), the cells wrap, so the list build's search
visits cell g - 1 from cell 0, and the drift wraps x into [0, L) (integration.py). A wrapped
axis needs at least three cells, so the search never visits one cell twice.

Order. A cell's linear index is c = rank[cc . col_stride] * grid[fast] + cc[fast] (cell_order):
columns of cells along the `fast` axis (the axis of fewest cells, a tie going to z, then y),
the columns numbered along a 2-D Hilbert curve over the other two axes. bin() sorts the beads
by (cell, pid); a reorder permutes them into that order, so it is also their memory order.

Why this order. The force loop reads every listed partner's position and radius (32 bytes)
and, for a contact, its velocities (96 more) wherever the partner lies in memory, about 450
bytes per bead and step, so the distance in memory between a pair's beads decides how much of
it is still in cache. On the DEM benchmark's bed (32,768 beads, 28^3 cells, the beads in the
lowest 13 layers), at the margin the lists settle at (0.1 d, 3.88 pairs per bead), the share
of listed pairs whose beads lie within 512 beads of each other in memory is 88.2% in this
order (4.9% beyond 2,048), 62.3% in the row-major order of x fastest and z slowest (36%
beyond 2,048, up to 2,859: a bead's partners one cell layer away) and 65.6% with the same
columns taken in row-major order; at the widest margin (0.3 d, 5.37 pairs per bead) 86.8%,
68.0% and 61.9%. In time (fused DEM steps on 2 CPU threads, 30 blocks, each paired with a
block of this order run in the same round in random sequence; paired medians and quartiles),
the row-major order takes 1.085x (0.959-1.158) this order's time, a second copy of this very
code 1.006x (0.919-1.062) and the row-major columns 0.997x (0.959-1.076): the gain, about
5-10% of the step, is the columns; Hilbert against row-major columns is not resolved, and the
curve is kept for its pair distances. The DEM's bits do not depend on the order (each bead's
sums have a fixed order whatever the memory order); the intruder's contact sum runs over the
beads in memory order, so its last bits do.

Fields: grid, inv_h, box, per_on (1 on a periodic axis), col_stride, fast_axis, col_rank (set by
configure); cell_id, cell_rank, cell_list, cell_count, cell_start, block_off (bin's output and
scratch). bin reads x, pid, the order fields; writes cell_count, cell_start, block_off,
cell_list, cell_id, cell_rank.
"""

import numpy as np
import taichi as ti

from ..layout import allocate, on_cpu
from . import constants, layout


def scan_blocks() -> tuple:
    """The block sizes of the exclusive scans on the current arch (constants.SCAN_BLOCKS_*)."""
    cpu = on_cpu()
    return constants.SCAN_BLOCKS_CPU if cpu else constants.SCAN_BLOCKS_GPU


def collect(owner, prefix: str, levels: int) -> tuple:
    """The fields prefix0, prefix1, ... of owner (a table's per-level fields) as a tuple."""
    return tuple(getattr(owner, f"{prefix}{lev}") for lev in range(levels))


def hilbert_index(m, a, b):
    """Position of cell (a, b) along the 2-D Hilbert curve over an m x m square (m a power of 2);
    a, b integers or integer arrays of the same shape (then an array of positions)."""
    a, b = np.array(a, dtype=np.int64), np.array(b, dtype=np.int64)
    d = np.zeros(np.broadcast(a, b).shape, np.int64)
    s = m // 2
    while s > 0:
        ra, rb = (a & s > 0).astype(np.int64), (b & s > 0).astype(np.int64)
        d += s * s * ((3 * ra) ^ rb)
        # turn the quadrant so that the curve continues within it (only bits below s are read on)
        flip = (rb == 0) & (ra == 1)
        a, b = np.where(flip, s - 1 - a, a), np.where(flip, s - 1 - b, b)
        swap = rb == 0
        a, b = np.where(swap, b, a), np.where(swap, a, b)
        s //= 2
    return d if d.ndim else int(d)


def cell_order(grid, fast=None, curve=True):
    """The binning cells' linear index: c = rank[cc . col_stride] * grid[fast] + cc[fast].

    The index is also the beads' memory order after a reorder (permute; the module docstring
    says why this order). Cells form columns along the `fast` axis (default: the axis of fewest
    cells, a tie going to z, then y: beads settle along z and rarely fill it), and the columns
    follow a 2-D Hilbert curve over the other two axes (curve=False: row-major, the higher axis
    slowest), which keeps most of a bead's partners within a few hundred beads in memory and
    every cell's column neighbours close along the curve.
    Returns (col_stride, fast, rank): rank[q] for the column q = cc . col_stride.
    """
    if fast is None:
        fast = min((0, 1, 2), key=lambda k: (grid[k], -k))
    a, b = [k for k in (0, 1, 2) if k != fast]  # b the higher axis: the slower one when row-major
    col_stride = [0, 0, 0]
    col_stride[a], col_stride[b] = 1, grid[a]
    qa, qb = np.meshgrid(np.arange(grid[a]), np.arange(grid[b]), indexing="xy")  # column q = qb * g_a + qa
    if curve:
        m = 1
        while m < max(grid[a], grid[b]):
            m *= 2
        key = hilbert_index(m, qa.ravel(), qb.ravel())
    else:
        key = np.arange(qa.size)
    rank = np.empty(key.size, np.int32)
    rank[np.argsort(key, kind="stable")] = np.arange(key.size, dtype=np.int32)
    return col_stride, fast, rank


def cell_indices(grid, cc, order=None):
    """numpy form of DEM.cell_index: the linear indices of the cells cc (an (n, 3) integer array)
    in `order` (a cell_order() result; default: cell_order(grid))."""
    col_stride, fast, rank = cell_order(grid) if order is None else order
    cc = np.asarray(cc)
    return rank[cc @ np.asarray(col_stride)] * grid[fast] + cc[:, fast]


class Cells:
    """The binning cells and the box geometry of the DEM (a part of :class:`~.solver.DEM`)."""

    def _alloc_cells(self, N, C):
        # cell (cx, cy, cz) -> index col_rank[cc . col_stride] * grid[fast] + cc[fast] (cell_order);
        # per_on: 1 on a periodic axis (periodic DEM only)
        allocate(self, layout.cell_fields(N, C, self.scan_sizes))
        self.block_off = collect(self, "block_off", len(self.scan_sizes))

    def _configure_cells(self, box, reach, per):
        """The grid for a box (cells at least reach wide, at most cell_capacity of them), its
        order and the periodic axes per (0/1 per axis)."""
        grid = [max(1, int(box[i] // reach)) for i in range(3)]
        while grid[0] * grid[1] * grid[2] > self.cell_capacity:
            k = int(np.argmax(grid))
            grid[k] = max(1, grid[k] // 2)
        short = [("xyz"[a], grid[a]) for a in range(3) if per[a] and grid[a] < 3]
        if short:
            raise ValueError(f"periodic axes need >= 3 binning cells of {reach:.4g} m: {short}")
        self.grid[None] = grid
        col_stride, fast, rank = cell_order(grid)
        self.col_stride[None] = col_stride
        self.fast_axis[None] = [int(k == fast) for k in range(3)]
        self.col_rank.from_numpy(np.concatenate([rank, np.zeros(self.cell_capacity - rank.size, np.int32)]))
        for a in range(3):
            self.per_on[a] = per[a]
        self.inv_h[None] = [grid[i] / box[i] for i in range(3)]
        self.box[None] = list(box)
        self.grid_shape = tuple(grid)

    @ti.func
    def nearest_image(self, d):
        """Pair vector d = x_i - x_j (or a displacement) reduced to the nearest periodic image,
        d_a <- d_a - L_a round(d_a/L_a) on the periodic axes (identity without them)."""
        r = d
        if ti.static(self.has_periodic):
            box = self.box[None]
            for a in ti.static(range(2)):
                if self.per_on[a]:
                    r[a] -= box[a] * ti.round(d[a] / box[a])
        return r

    @ti.func
    def cell_coords(self, p):
        g = self.grid[None]
        c = ti.cast(ti.floor(p * self.inv_h[None]), ti.i32)
        return ti.max(ti.min(c, g - 1), 0)

    @ti.func
    def cell_span(self, p, wrap):
        """The cell coordinates of the point p for a search's bounds: clamped to the grid on the
        axes with wrap[a] = 0, on the wrapped ones taken to [-1, grid] (the search wraps them)."""
        g = self.grid[None]
        c = ti.cast(ti.floor(ti.max(ti.min(p * self.inv_h[None], g), -1.0)), ti.i32)
        return ti.select(wrap != 0, c, ti.max(ti.min(c, g - 1), 0))

    @ti.func
    def cell_index(self, cc):
        """Linear index of the binning cell cc (cell_order). Reads col_stride, fast_axis, col_rank, grid."""
        f = self.fast_axis[None]
        return self.col_rank[cc.dot(self.col_stride[None])] * self.grid[None].dot(f) + cc.dot(f)

    @ti.func
    def _exclusive_scan(self, count: ti.template(), start: ti.template(), blocks: ti.template(), m):
        """start[c] = count[0] + ... + count[c - 1] for c <= m (start[m]: the total), in blocks
        of scan_sizes (scan_blocks): block totals in parallel, the totals of the last level
        serially (few), then back down each level in parallel.
        Reads count; writes blocks, start."""
        sizes = ti.static(self.scan_sizes)
        B1 = ti.static(sizes[0])
        b1 = ti.static(blocks[0])
        nb1 = (m + B1 - 1) // B1
        for b in range(nb1):
            s = 0
            for c in range(b * B1, ti.min((b + 1) * B1, m)):
                s += count[c]
            b1[b] = s
        if ti.static(len(sizes) == 1):
            for _ in range(1):  # serial
                acc = 0
                for q in range(nb1):
                    s = b1[q]
                    b1[q] = acc
                    acc += s
                start[m] = acc
        else:
            B2 = ti.static(sizes[1])
            b2 = ti.static(blocks[1])
            nb2 = (nb1 + B2 - 1) // B2
            for b in range(nb2):
                s = 0
                for q in range(b * B2, ti.min((b + 1) * B2, nb1)):
                    s += b1[q]
                b2[b] = s
            for _ in range(1):  # serial
                acc = 0
                for q in range(nb2):
                    s = b2[q]
                    b2[q] = acc
                    acc += s
                start[m] = acc
            for b in range(nb2):
                s = b2[b]
                for q in range(b * B2, ti.min((b + 1) * B2, nb1)):
                    t = b1[q]
                    b1[q] = s
                    s += t
        for b in range(nb1):
            s = b1[b]
            for c in range(b * B1, ti.min((b + 1) * B1, m)):
                start[c] = s
                s += count[c]

    @ti.kernel
    def bin(self):
        """Counting sort into cells. Reads x, pid; writes cell_count, cell_start, cell_list, cell_id, cell_rank."""
        g = self.grid[None]
        nc = g[0] * g[1] * g[2]
        n = self.n[None]
        for c in range(nc):
            self.cell_count[c] = 0
        for i in range(n):
            c = self.cell_index(self.cell_coords(self.x[i]))
            self.cell_id[i] = c
            self.cell_rank[i] = ti.atomic_add(self.cell_count[c], 1)
        self._exclusive_scan(self.cell_count, self.cell_start, self.block_off, nc)  # cell_start[nc] = n
        for i in range(n):
            self.cell_list[self.cell_start[self.cell_id[i]] + self.cell_rank[i]] = i
        for c in range(nc):
            # insertion sort of the cell's beads by pid: a fixed neighbour order
            a, e = self.cell_start[c], self.cell_start[c + 1]
            for k in range(a + 1, e):
                item = self.cell_list[k]
                key = self.pid[item]
                m = k - 1
                while m >= a and self.pid[self.cell_list[m]] > key:
                    self.cell_list[m + 1] = self.cell_list[m]
                    m -= 1
                self.cell_list[m + 1] = item
