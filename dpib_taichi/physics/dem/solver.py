"""Soft-sphere DEM on Taichi fields: binning, contacts with history, walls, integration.

Equations (Xu et al. 2013, Eqs. 1-4): m_a dv_a/dt = m_a g + F_ext,a + sum_b F_ab,
I_a dw_a/dt = sum_b T_ab with I_a = (2/5) m_a R_a^2 and the contact law of
:mod:`.laws` (bead-bead and bead-wall).

Integrator: velocity Verlet (kick-drift-kick), second order and symplectic
for the conservative part; the same half-kick scheme for the angular velocity:
    v^{n+1/2} = v^n + (dt/2) F^n/m,   x^{n+1} = x^n + dt v^{n+1/2}
    F^{n+1} = F(x^{n+1}, v^{n+1/2}, w^{n+1/2}, d_t)   (dashpots see half-step velocities)
    v^{n+1} = v^{n+1/2} + (dt/2) F^{n+1}/m
The tangential displacement d_t advances with v_t^{n+1/2} dt.

Neighbours: a counting sort of beads into cells no smaller than d_max + LIST_MARGIN
d_min (integer atomics only), then each cell's list is ordered by particle
id; from the cells, half Verlet lists: a pair (i, j) is listed once, by the bead
of lower pid (its owner), and a reverse list tells each bead which owners list it.
The lists reach a margin beyond contact that adapt_margin() chooses at each
build (0.1-0.3 d_min); kick_drift() calls for a build before any pair that can
touch within the coming window could be missing. Forces in two passes (forces()):
each bead sums gravity, its own pairs (partners of higher pid, in pid order;
the law evaluated once per pair), walls and the rest, and leaves the partner's
share of each own contact (-F and the partner's torque) in the partner's inbox;
then each bead adds its inbox in owner-pid order. So each bead's sum has a
fixed order: the same bits for any thread count, memory order or margin
(README, Model and numerics), without float atomics, and F_j = -F_i exactly.
Float atomics are used only for diagnostics (maximum overlap, energy sums).

Contact history: the owner's list entry of a pair holds its tangential displacement d_t
(zero: no history; the partner holds no copy, its d_t is the negative), read and rewritten in
sequence by the force loop, like the neighbour pages of LAMMPS's fix neigh/history. The lists
hold memory indices, so before they are rebuilt or the beads reordered (and when the state
is read) the history goes to per-owner slots stored by the bead's persistent id ``pid``:
`slots` entries (partner pid, d_t); the new lists take it back from there. A bead that owns
more contacts than slots sets the overflow flag and stops the run. Bead-wall (and
bead-intruder) history is per bead, by memory index, permuted with the beads; checkpoints
store all history by pid. (A checkpoint written when each bead kept its own copy of a pair's
history still resumes: the owner's copy is the one read, the partner's lapses.)

Periodic side boundaries (only when the DEM is built with ``periodic=True``; nothing of
this is compiled otherwise): the axes named at configure() (x and/or y) have no faces;
a bead leaving through one re-enters through the opposite one (x <- x - L floor(x/L) after
each drift), pair vectors take the nearest image, d <- d - L round(d/L), and the binning
cells wrap, so a bead at x = 0 sees its neighbours at x = L. The wrapped axis needs at least
three binning cells (so the 27-cell search never visits one cell twice).

Intruder (only when the DEM is built with one; nothing is allocated or compiled otherwise):
each bead tests its distance to the intruder's centre in the force loop and, in contact,
gets the same spring-dashpot law with R_b = R_I, m_eff = (1/m_a + 1/m_I)^-1 and its own
history field ``int_dt`` (by memory index, permuted with the beads: a bead touches one intruder).
The bead writes the reaction (-F, and the torque about the intruder's centre
(R_I n) x (-F_t)) to a per-bead buffer; :meth:`intruder_contacts` then sums the buffer in
fixed blocks of memory indices, and the blocks serially, so F_contact is a reduction in a
fixed order (no float atomics: the same bits for any thread count), and adds the
intruder-wall contacts (the wall law with m_eff = m_I).
"""

import numpy as np
import taichi as ti

from .constants import (LIST_MARGIN, LIST_MARGIN_MIN, MARGIN_LONG, MARGIN_SHORT, MARGIN_STEP, NEIGHBOURS,
                        PAIRS_PER_BEAD, SKIN, cell_reach)
from .laws import damping_coefficients, spring_dashpot

FACES = ("x-", "x+", "y-", "y+", "z-", "z+")
SCAN_BLOCK = 1024
BIG = 2 ** 31 - 1

# flag slots: the smallest offending particle id per guard, BIG when clear
F_OVERFLOW, F_OVERLAP, F_NAN, F_ESCAPE, F_NEIGHBOURS, F_INTRUDER = 0, 1, 2, 3, 4, 5
N_FLAGS = 6
# F_INTRUDER holds one of these codes (BIG when clear)
I_NAN, I_ESCAPE, I_OVERLAP = 0, 1, 2
REDUCE_BLOCK = 1024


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

    The index is also the beads' memory order after a reorder (permute), and the force loop
    reads each partner's state wherever it lies, so the order decides how much of it is still
    in cache. Cells form columns along the `fast` axis (default: the axis of fewest cells, a
    tie going to z, then y: beads settle along z and rarely fill it), and the columns follow
    a 2-D Hilbert curve over the other two axes (curve=False: row-major, the higher axis
    slowest), which keeps most of a bead's partners within a few hundred beads in memory and
    every cell's column neighbours close along the curve. On the benchmark bed (28^3 cells,
    the beads in the lowest 13 layers) 88% of the listed pairs lie within 512 beads of each
    other; the row-major order of x fastest and z slowest had 62% and the rest ~2,700 apart.
    The DEM's bits do not depend on it (each bead's sums have a fixed order whatever the memory
    order); the intruder's contact sum runs over beads in memory order, so its last bits do.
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


@ti.func
def finite3(a):
    """True when all three components are finite. NaN and inf are tested on the bits
    (ti.math.isnan, isinf): a fast-math compilation (the GPU's) may assume x == x and fold
    the usual NaN test away."""
    ok = True
    for k in ti.static(range(3)):
        if ti.math.isnan(a[k]) or ti.math.isinf(a[k]):
            ok = False
    return ok


@ti.data_oriented
class DEM:
    """All bead fields (allocated once, for ``capacity`` beads) and the DEM kernels.

    Run-time values (bead count, box, walls, contact parameters, grid) live in
    small fields, so one compiled instance serves any scene that fits.
    ext_force: allocate f_ext (gas forces, added to every step's force).
    body: a physics.intruder.Intruder in contact with the beads and walls (None: no intruder,
    no intruder fields or code).
    """

    def __init__(self, capacity: int, cell_capacity: int, slots: int = 16, ext_force: bool = False,
                 neighbours: int = NEIGHBOURS, body=None, periodic: bool = False):
        N, C, S, NB = int(capacity), int(cell_capacity), int(slots), int(neighbours)
        self.capacity, self.cell_capacity, self.slots, self.max_neighbours = N, C, S, NB
        self.has_ext = bool(ext_force)
        self.body = body
        self.has_body = body is not None
        self.has_periodic = bool(periodic)
        if self.has_periodic and self.has_body:
            raise ValueError("periodic side boundaries with an intruder are not supported")
        v3 = lambda shape: ti.Vector.field(3, float, shape)  # noqa: E731
        # state, by memory index
        # placed side by side what the pair loop reads of a partner: (x, R) for every listed
        # pair, (v, w, vp, wp) for a contact (96 bytes: two cache lines; the pair's sqrt(m_eff)
        # comes with the list entry)
        vs = lambda: ti.Vector.field(3, float)  # noqa: E731
        self.x, self.v, self.w = vs(), vs(), vs()
        self.vp, self.wp = vs(), vs()  # velocities predicted at t^{n+1} for the dashpots
        self.radius = ti.field(float)
        ti.root.dense(ti.i, N).place(self.x, self.radius)
        ti.root.dense(ti.i, N).place(self.v, self.w, self.vp, self.wp)
        self.inv_mass, self.pid = ti.field(float, N), ti.field(ti.i32, N)
        self.f, self.t = v3(N), v3(N)
        self.mass = ti.field(float, N)
        self.inv_inertia = ti.field(float, N)
        if self.has_ext:
            self.f_ext = v3(N)
        # contact history between list builds: with the list entry (pair_dt below); across a
        # build, a reorder and in checkpoints: per owner, by pid (the slots)
        self.hist_n = ti.field(ti.i32, N)
        self.hist_pid = ti.field(ti.i32, (N, S))
        self.hist_dt = v3((N, S))
        self.hist_in_lists = False  # host: pair_dt holds the history (the slots are stale)
        # bead-wall history, by memory index (permuted with the beads)
        self.wall_dt = v3((N, 6))
        self.wall_mask = ti.field(ti.i32, N)  # bit wl: wall_dt[i, wl] may be nonzero
        # neighbour lists (memory indices, ordered by partner pid), rebuilt on a displacement trigger
        # half lists: bead i lists the partners of higher pid (it owns those pairs), first in
        # a row nbr[i, :nbr_n[i]] (the build's scratch), then packed (CSR, what the force
        # loop walks): i's pairs are the entries e in [own_start[i], own_start[i + 1]), each
        # with its partner pair_j[e], its inbox position rpos[e] and the pair's tangential
        # displacement pair_dt[e] (zero: no history) and sqrt(m_eff) pair_sm[e] (set at the
        # build). The partners' side is CSR too: bead j's
        # owners' entries are rev[rev_start[j] : + rev_n[j]], in owner-pid order; the owner's
        # entry e leaves the partner's share of the pair in inbox[rpos[e]], stamped with the
        # step's stamp
        P = N * PAIRS_PER_BEAD
        self.pair_capacity = P
        self.nbr_n = ti.field(ti.i32, N)
        self.nbr = ti.field(ti.i32, (N, NB))
        self.own_start = ti.field(ti.i32, N + 1)
        self.pair_j = ti.field(ti.i32, P)
        self.pair_owner = ti.field(ti.i32, P)
        self.rpos = ti.field(ti.i32, P)
        self.pair_dt = v3(P)
        self.pair_sm = ti.field(float, P)  # sqrt(m_eff) of the pair
        self.rev_n = ti.field(ti.i32, N)
        self.rev_fill = ti.field(ti.i32, N)
        self.rev_start = ti.field(ti.i32, N + 1)
        self.bead_block = ti.field(ti.i32, (N + SCAN_BLOCK - 1) // SCAN_BLOCK + 1)  # scan scratch
        self.rev = ti.field(ti.i32, P)
        self.inbox = ti.Vector.field(6, float, P)  # (force, torque) on the partner
        self.inbox_stamp = ti.field(ti.i32, P)
        self.stamp = ti.field(ti.i32, ())
        self.x_ref = v3(N)
        self.rebuild = ti.field(ti.i32, ())
        self.margin = ti.field(float, ())  # list reach beyond contact (m)
        self.builds = 0
        self.since_build = 0  # DEM steps since the last list build
        self.margin_range = (0.0, 0.0)
        self.margin_now = 0.0
        # cells
        self.cell_id = ti.field(ti.i32, N)
        self.cell_rank = ti.field(ti.i32, N)
        self.cell_list = ti.field(ti.i32, N)
        self.cell_count = ti.field(ti.i32, C)
        self.cell_start = ti.field(ti.i32, C + 1)
        self.block_off = ti.field(ti.i32, (C + SCAN_BLOCK - 1) // SCAN_BLOCK + 1)
        # reorder scratch
        self.tmp_v = v3(N)
        self.tmp_s = ti.field(float, N)
        self.tmp_i = ti.field(ti.i32, N)
        self.perm = ti.field(ti.i32, N)
        # run-time parameters
        self.n = ti.field(ti.i32, ())
        self.grid = ti.Vector.field(3, ti.i32, ())
        # cell (cx, cy, cz) -> index col_rank[cc . col_stride] * grid[fast] + cc[fast] (cell_order)
        self.col_stride = ti.Vector.field(3, ti.i32, ())
        self.fast_axis = ti.Vector.field(3, ti.i32, ())  # the unit vector of the fast axis
        self.col_rank = ti.field(ti.i32, C)
        self.inv_h = ti.Vector.field(3, float, ())
        self.box = ti.Vector.field(3, float, ())
        self.per_on = ti.field(ti.i32, 3)  # 1 on a periodic axis (periodic DEM only)
        self.gravity = ti.Vector.field(3, float, ())
        self.wall_on = ti.field(ti.i32, 6)
        # [pair type: 0 bead-bead, 1 bead-wall, 2 bead-intruder, 3 intruder-wall][k_n, k_t, c_n, c_t, mu]
        self.law = ti.field(float, (4, 5))
        self.fixed = ti.field(ti.i32, ())
        self.overlap_limit = ti.field(float, ())
        self.skin = ti.field(float, ())  # gap within which a contact may start inside a step
        self.d_max = ti.field(float, ())
        # diagnostics
        self.max_overlap = ti.field(float, ())
        self.flags = ti.field(ti.i32, N_FLAGS)
        self.n_escaped = ti.field(ti.i32, ())  # beads taken out through an open face (park_escaped)
        self.sums = ti.field(float, 12)
        if body is not None:
            self.int_dt = v3(N)  # bead-intruder tangential displacement, by memory index
            self.c_on = ti.field(ti.i32, N)  # bead i touches the intruder (memory index)
            self.c_f, self.c_t = v3(N), v3(N)  # its force and torque on the intruder
            nb = (N + REDUCE_BLOCK - 1) // REDUCE_BLOCK
            self.blk_f, self.blk_t = v3(nb), v3(nb)
            self.int_wall_dt = v3(6)
            self.int_overlap = ti.field(float, ())  # largest intruder overlap / smaller diameter

    # ------------------------------------------------------------ set-up
    def configure(self, box, walls, gravity, law_pp, law_pw, d_max, d_min=None, fixed=False,
                  overlap_limit=0.1, law_pi=None, law_iw=None, periodic=()):
        """Set the run-time parameters; grid cells are at least d_max + skin wide.

        skin = SKIN * d_min: pairs closer than that are tested for a contact that
        starts inside the coming step (see laws.contact_window).
        periodic: the axes ("x", "y") that wrap (a DEM built with periodic=True); their faces
        must not be walls.
        """
        per = [int("xyz"[a] in periodic) for a in range(3)]
        if any(per) and not self.has_periodic:
            raise ValueError(f"periodic axes {list(periodic)}: this DEM was built without periodic=True")
        if per[2]:
            raise ValueError("periodic: z cannot wrap (gravity and the inflow act along z)")
        both = [f for f in walls if per["xyz".index(f[0])]]
        if both:
            raise ValueError(f"walls {both} lie on periodic axes")
        d_min = d_max if d_min is None else d_min
        skin = SKIN * d_min
        self.skin[None] = skin
        self.margin_range = (LIST_MARGIN_MIN * d_min, LIST_MARGIN * d_min)
        self.margin_now = self.margin_range[1]
        self.margin[None] = self.margin_now
        self.d_max[None] = d_max
        reach = cell_reach(d_max, d_min)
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
        self.gravity[None] = list(gravity)
        for k, face in enumerate(FACES):
            self.wall_on[k] = 1 if face in walls else 0
        laws = (law_pp, law_pw, law_pi or law_pp, law_iw or law_pw)
        for row, law in enumerate(laws):
            for col, val in enumerate((law.k_n, law.k_t, law.c_n, law.c_t, law.friction)):
                self.law[row, col] = val
        self.fixed[None] = 1 if fixed else 0
        self.overlap_limit[None] = overlap_limit
        self.grid_shape = tuple(grid)

    def load(self, position, velocity, angular_velocity, radius, density=None, mass=None, pid=None):
        """Copy a bead set in (numpy, SI); history cleared; pid defaults to 0..n-1."""
        n = int(radius.shape[0])
        if n > self.capacity:
            raise ValueError(f"{n} beads exceed the capacity {self.capacity}")
        if mass is None:
            mass = density * 4.0 / 3.0 * np.pi * radius ** 3
        if pid is None:
            pid = np.arange(n, dtype=np.int32)
        self.n[None] = n
        pad = self.capacity - n
        z3 = np.zeros((pad, 3))
        self.x.from_numpy(np.concatenate([position, z3]))
        self.v.from_numpy(np.concatenate([velocity, z3]))
        self.w.from_numpy(np.concatenate([angular_velocity, z3]))
        r = np.concatenate([radius, np.ones(pad)])
        m = np.concatenate([mass, np.ones(pad)])
        self.radius.from_numpy(r)
        self.mass.from_numpy(m)
        taken = m <= 0.0  # beads taken out of the run (park_escaped): no inertia, no response
        with np.errstate(divide="ignore"):
            self.inv_mass.from_numpy(np.where(taken, 0.0, 1.0 / m))
            self.inv_inertia.from_numpy(np.where(taken, 0.0, 1.0 / (0.4 * m * r * r)))
        self.pid.from_numpy(np.concatenate([pid, np.arange(n, self.capacity)]).astype(np.int32))
        self.f.fill(0)
        self.t.fill(0)
        self.hist_n.fill(0)
        self.hist_pid.fill(-1)
        self.hist_dt.fill(0)
        self.hist_in_lists = False  # the lists are built from the slots (rebuild_lists)
        self.wall_dt.fill(0)
        self.wall_mask.fill(0)
        if self.has_ext:
            self.f_ext.fill(0)
        self.n_escaped[None] = 0
        if self.body is not None:
            self.int_dt.fill(0)
            self.c_on.fill(0)
            self.int_wall_dt.fill(0)
            self.int_overlap[None] = 0.0
        self.clear_flags()
        self.max_overlap[None] = 0.0

    def clear_flags(self):
        for k in range(N_FLAGS):
            self.flags[k] = BIG

    # ------------------------------------------------------------ kernels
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
    def cell_index(self, cc):
        """Linear index of the binning cell cc (cell_order). Reads col_stride, fast_axis, col_rank, grid."""
        f = self.fast_axis[None]
        return self.col_rank[cc.dot(self.col_stride[None])] * self.grid[None].dot(f) + cc.dot(f)

    @ti.func
    def own_entries(self, i):
        """Bead i's packed own list: the entries e in [a, b) (capped at the pair store's size,
        so a store that overflowed at the build is never read past its end)."""
        return self.own_start[i], ti.min(self.own_start[i + 1], self.pair_capacity)

    @ti.func
    def _exclusive_scan(self, count: ti.template(), start: ti.template(), block: ti.template(), m):
        """start[c] = count[0] + ... + count[c - 1] for c <= m (start[m]: the total). Block sums of
        SCAN_BLOCK entries in parallel, the block totals serially (few), then each block.
        Reads count; writes block, start."""
        nb = (m + SCAN_BLOCK - 1) // SCAN_BLOCK
        for b in range(nb):
            s = 0
            for c in range(b * SCAN_BLOCK, ti.min((b + 1) * SCAN_BLOCK, m)):
                s += count[c]
            block[b] = s
        for _ in range(1):  # serial
            acc = 0
            for q in range(nb):
                s = block[q]
                block[q] = acc
                acc += s
            start[m] = acc
        for b in range(nb):
            s = block[b]
            for c in range(b * SCAN_BLOCK, ti.min((b + 1) * SCAN_BLOCK, m)):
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

    @ti.kernel
    def forces(self, dt: float, kick: ti.i32):
        """Contact, wall, gravity (and external) forces and torques, in two passes.

        Pass 1, over all beads: F_i = m_i g + own pairs (partners of higher pid, in pid
        order; the law evaluated once per pair) + walls (+ intruder, + external); the
        partner's share of each own pair in contact, (-F, (R_j n) x (-F_t)), goes to the
        partner's inbox with this call's stamp. Pass 2: each bead adds the inbox entries
        that carry the stamp, in owner-pid order, and with kick >= 1 takes the second
        half kick, v += (dt/2) F/m, w += (dt/2) T/I (fixed beds excepted); with kick = 2
        also the next step's first half kick and drift (_kick_drift_bead: see advance()).
        Each bead's sum has a fixed order, so the bits do not depend on the thread count
        or the memory order, and F_j = -F_i exactly (momentum to round-off).

        Each own entry's tangential displacement is read and rewritten in place (zero when
        the pair does not touch); more own contacts than history slots set the overflow flag.

        Reads x, v, w, vp, wp, radius, mass, inv_mass, pid, own_start, pair_j, rpos, pair_dt, pair_sm,
        wall_dt, wall_mask, rev_start, rev_n, inbox, inbox_stamp (and x_ref, margin with kick = 2);
        writes stamp, pair_dt, inbox, inbox_stamp, f, t (and v, w with kick; x, vp, wp, rebuild
        with kick = 2), wall_dt, wall_mask, max_overlap, flags.
        """
        self.stamp[None] = (self.stamp[None] + 1) % BIG
        stamp = self.stamp[None]
        grav = self.gravity[None]
        box = self.box[None]
        S = ti.static(self.slots)
        P = ti.static(self.pair_capacity)
        k_n, k_t, c_n, c_t, mu = (self.law[0, 0], self.law[0, 1], self.law[0, 2],
                                  self.law[0, 3], self.law[0, 4])
        wk_n, wk_t, wc_n, wc_t, wmu = (self.law[1, 0], self.law[1, 1], self.law[1, 2],
                                       self.law[1, 3], self.law[1, 4])
        limit = self.overlap_limit[None]
        skin = self.skin[None]
        eta_n0, eta_t0 = damping_coefficients(c_n, c_t, k_n, k_t, 1.0)  # per sqrt(kg)
        weta_n0, weta_t0 = damping_coefficients(wc_n, wc_t, wk_n, wk_t, 1.0)
        for i in range(self.n[None]):  # pass 1
            xi, vi, wi = self.x[i], self.v[i], self.w[i]
            vpi, wpi = self.vp[i], self.wp[i]
            ri, mi, p = self.radius[i], self.mass[i], self.pid[i]
            inv_mi = self.inv_mass[i]
            fi = mi * grav
            ti_ = ti.Vector([0.0, 0.0, 0.0])
            touching = 0
            worst = 0.0
            e0, e1 = self.own_entries(i)
            for e in range(e0, e1):
                d_old = self.pair_dt[e]
                held = d_old.dot(d_old) > 0.0
                j = self.pair_j[e]
                d = self.nearest_image(xi - self.x[j])
                rj = self.radius[j]
                rsum = ri + rj
                dist2 = d.dot(d)
                reach = rsum + skin
                near = dist2 < reach * reach and dist2 > 0.0
                if near and dist2 >= rsum * rsum:
                    # apart now: in contact for part of the window only if the gap
                    # closes (or opened) within half a step (laws.contact_window).
                    # gap >= (dist2 - rsum^2)/(2 reach), so |v_rel| dt/2 below that
                    # rejects without a square root
                    dvp = vpi - self.vp[j]
                    bound = (dist2 - rsum * rsum) / (reach * dt + 1e-300)
                    if dvp.dot(dvp) < bound * bound:
                        near = False
                    else:
                        gap = ti.sqrt(dist2) - rsum
                        rate = dvp.dot(d) / (gap + rsum)
                        near = ti.abs(rate) * 0.5 * dt > gap
                if near:
                    inv_dist = ti.rsqrt(dist2)
                    nrm = d * inv_dist
                    delta = rsum - dist2 * inv_dist
                    s_m = self.pair_sm[e]  # sqrt(m_eff)
                    eta_n, eta_t = eta_n0 * s_m, eta_t0 * s_m
                    v_half = vi - self.v[j] + nrm.cross(ri * wi + rj * self.w[j])
                    v_rel = vpi - self.vp[j] + nrm.cross(ri * wpi + rj * self.wp[j])
                    f_n, f_t, d_c, phi = spring_dashpot(
                        delta, nrm, v_half, v_rel, d_old, k_n, k_t, eta_n, eta_t, mu, dt)
                    if phi > 0.0:
                        self.pair_dt[e] = d_c
                        held = False
                        touching += 1
                        F = f_n * nrm + f_t
                        fi += F
                        ti_ += (-ri * nrm).cross(f_t)
                        t_j = (rj * nrm).cross(-f_t)
                        r = self.rpos[e]  # (every packed entry has its place: rev holds them all)
                        self.inbox[r] = ti.Vector([-F[0], -F[1], -F[2], t_j[0], t_j[1], t_j[2]])
                        self.inbox_stamp[r] = stamp
                        # a pair's overlap counts for both beads; the owner's pid is the smaller
                        worst = ti.max(worst, delta / (2.0 * ti.min(ri, rj)))
                if held:  # the contact ended
                    self.pair_dt[e] = ti.Vector([0.0, 0.0, 0.0])
            if touching > S:  # more own contacts than the slots that carry them across a build
                ti.atomic_min(self.flags[F_OVERFLOW], p)
            # box walls: plane at 0 (normal +e) or at L (normal -e); most beads are far from all
            # (a bead far from all walls only clears the wall history it may still hold)
            near_wall = ti.min(xi.min(), (box - xi).min()) < ri + skin and ri > 0.0  # (not a bead taken out)
            wall_held = self.wall_mask[i]  # bit wl: wall_dt[i, wl] may be nonzero
            if near_wall:
                s_w = ti.rsqrt(inv_mi)  # sqrt(m)
                weta_n, weta_t = weta_n0 * s_w, weta_t0 * s_w
                wmask = 0
                for wl in range(6):
                    axis = wl // 2
                    e = ti.Vector([ti.cast(axis == 0, float), ti.cast(axis == 1, float), ti.cast(axis == 2, float)])
                    side = ti.cast(wl % 2, float)
                    nrm = (1.0 - 2.0 * side) * e
                    dist = (1.0 - side) * xi.dot(e) + side * (box - xi).dot(e)
                    delta = ri - dist
                    bit = 1 << wl
                    if self.wall_on[wl] and delta > -skin:
                        d_old = ti.Vector([0.0, 0.0, 0.0])
                        if wall_held & bit:
                            d_old = self.wall_dt[i, wl]
                        v_half = vi + nrm.cross(ri * wi)
                        v_rel = vpi + nrm.cross(ri * wpi)
                        f_n, f_t, d_w, phi = spring_dashpot(
                            delta, nrm, v_half, v_rel, d_old, wk_n, wk_t, weta_n, weta_t, wmu, dt)
                        if phi > 0.0:
                            self.wall_dt[i, wl] = d_w
                            wmask |= bit
                            fi += f_n * nrm + f_t
                            ti_ += (-ri * nrm).cross(f_t)
                            worst = ti.max(worst, delta / (2.0 * ri))
                    if (wall_held & bit) and not (wmask & bit):  # the contact ended
                        self.wall_dt[i, wl] = ti.Vector([0.0, 0.0, 0.0])
                self.wall_mask[i] = wmask
            elif wall_held != 0:
                for wl in range(6):
                    self.wall_dt[i, wl] = ti.Vector([0.0, 0.0, 0.0])
                self.wall_mask[i] = 0
            if ti.static(self.has_body):
                f_b, t_b, w_b = self._bead_intruder(i, p, xi, vi, wi, vpi, wpi, ri, inv_mi, skin, dt)
                fi += f_b
                ti_ += t_b
                worst = ti.max(worst, w_b)
            if ti.static(self.has_ext):
                fi += self.f_ext[i]
            self.f[i] = fi
            self.t[i] = ti_
            if worst > self.max_overlap[None]:
                ti.atomic_max(self.max_overlap[None], worst)
            if worst > limit:
                ti.atomic_min(self.flags[F_OVERLAP], p)
        moving = kick != 0 and self.fixed[None] == 0
        half_margin = 0.5 * self.margin[None]
        for i in range(self.n[None]):  # pass 2: the partners' shares, in owner-pid order
            fi = self.f[i]
            ti_ = self.t[i]
            a0 = self.rev_start[i]
            for a in range(a0, ti.min(a0 + self.rev_n[i], P)):
                if self.inbox_stamp[a] == stamp:
                    c = self.inbox[a]
                    fi += ti.Vector([c[0], c[1], c[2]])
                    ti_ += ti.Vector([c[3], c[4], c[5]])
            self.f[i] = fi
            self.t[i] = ti_
            if moving:
                self.v[i] += 0.5 * dt * fi * self.inv_mass[i]
                self.w[i] += 0.5 * dt * ti_ * self.inv_inertia[i]
                if kick == 2:  # the next step's first half kick and drift (advance())
                    self._kick_drift_bead(i, dt, half_margin)

    @ti.func
    def _bead_intruder(self, i, p, xi, vi, wi, vpi, wpi, ri, inv_mi, skin, dt):
        """Contact of bead i (pid p) with the intruder: (force, torque on the bead, overlap
        fraction). Writes int_dt[i], c_on[i] and, in contact, c_f[i], c_t[i]."""
        B = self.body
        f_b = ti.Vector([0.0, 0.0, 0.0])
        t_b = ti.Vector([0.0, 0.0, 0.0])
        worst = 0.0
        on = 0
        d_new = ti.Vector([0.0, 0.0, 0.0])
        RI = B.radius_f[None]
        d = xi - B.x[None]
        rsum = ri + RI
        dist2 = d.dot(d)
        reach = rsum + skin
        near = dist2 < reach * reach and dist2 > 0.0
        if near and dist2 >= rsum * rsum:  # the window test of the bead-bead loop
            gap = ti.sqrt(dist2) - rsum
            rate = (vpi - B.vp[None]).dot(d) / (gap + rsum)
            near = ti.abs(rate) * 0.5 * dt > gap
        if near:
            inv_dist = ti.rsqrt(dist2)
            nrm = d * inv_dist
            delta = rsum - dist2 * inv_dist
            eta_n, eta_t = damping_coefficients(self.law[2, 2], self.law[2, 3], self.law[2, 0],
                                                self.law[2, 1], inv_mi + B.inv_mass[None])
            v_half = vi - B.v[None] + nrm.cross(ri * wi + RI * B.omega[None])
            v_rel = vpi - B.vp[None] + nrm.cross(ri * wpi + RI * B.wp[None])
            f_n, f_t, d_i, phi = spring_dashpot(delta, nrm, v_half, v_rel, self.int_dt[i],
                                                self.law[2, 0], self.law[2, 1], eta_n, eta_t,
                                                self.law[2, 4], dt)
            if phi > 0.0:
                d_new = d_i
                on = 1
                F = f_n * nrm + f_t
                f_b = F
                t_b = (-ri * nrm).cross(f_t)
                self.c_f[i] = -F
                self.c_t[i] = (RI * nrm).cross(-f_t)
                worst = delta / (2.0 * ti.min(ri, RI))
        self.int_dt[i] = d_new
        self.c_on[i] = on
        return f_b, t_b, worst

    @ti.kernel
    def intruder_contacts(self, dt: float):
        """F_contact, T_contact on the intruder: the bead reactions summed in fixed blocks of
        REDUCE_BLOCK memory indices, the block sums serially, plus the intruder-wall contacts.
        Reads c_on, c_f, c_t, body x, v, omega, vp, wp, int_wall_dt, box, walls;
        writes blk_f, blk_t, int_wall_dt, body.f_contact, body.t_contact, int_overlap, flags."""
        n = self.n[None]
        nb = (n + REDUCE_BLOCK - 1) // REDUCE_BLOCK
        for b in range(nb):
            sf = ti.Vector([0.0, 0.0, 0.0])
            st = ti.Vector([0.0, 0.0, 0.0])
            for i in range(b * REDUCE_BLOCK, ti.min((b + 1) * REDUCE_BLOCK, n)):
                if self.c_on[i]:
                    sf += self.c_f[i]
                    st += self.c_t[i]
            self.blk_f[b] = sf
            self.blk_t[b] = st
        for _ in range(1):  # serial
            B = self.body
            sf = ti.Vector([0.0, 0.0, 0.0])
            st = ti.Vector([0.0, 0.0, 0.0])
            for b in range(nb):
                sf += self.blk_f[b]
                st += self.blk_t[b]
            X, R = B.x[None], B.radius_f[None]
            box = self.box[None]
            skin = self.skin[None]
            worst = 0.0
            eta_n, eta_t = damping_coefficients(self.law[3, 2], self.law[3, 3], self.law[3, 0],
                                                self.law[3, 1], B.inv_mass[None])
            for wl in range(6):
                d_new = ti.Vector([0.0, 0.0, 0.0])
                if self.wall_on[wl]:
                    axis = wl // 2
                    e = ti.Vector([ti.cast(axis == 0, float), ti.cast(axis == 1, float),
                                   ti.cast(axis == 2, float)])
                    side = ti.cast(wl % 2, float)
                    nrm = (1.0 - 2.0 * side) * e
                    dist = (1.0 - side) * X.dot(e) + side * (box - X).dot(e)
                    delta = R - dist
                    if delta > -skin:
                        v_half = B.v[None] + nrm.cross(R * B.omega[None])
                        v_rel = B.vp[None] + nrm.cross(R * B.wp[None])
                        f_n, f_t, d_w, phi = spring_dashpot(
                            delta, nrm, v_half, v_rel, self.int_wall_dt[wl], self.law[3, 0],
                            self.law[3, 1], eta_n, eta_t, self.law[3, 4], dt)
                        if phi > 0.0:
                            d_new = d_w
                            sf += f_n * nrm + f_t
                            st += (-R * nrm).cross(f_t)
                            worst = ti.max(worst, delta / (2.0 * R))
                self.int_wall_dt[wl] = d_new
            B.f_contact[None] = sf
            B.t_contact[None] = st
            self.int_overlap[None] = ti.max(self.int_overlap[None], worst)
            if worst > self.overlap_limit[None]:
                self.flags[F_INTRUDER] = I_OVERLAP

    @ti.kernel
    def kick_drift(self, dt: float):
        """Half kick, drift, and the velocity prediction for the dashpots (_kick_drift_bead).

        Reads f, t, inv_mass, inv_inertia, x_ref, margin; writes v, w, x, vp, wp, rebuild.
        """
        half_margin = 0.5 * self.margin[None]
        moving = self.fixed[None] == 0
        for i in range(self.n[None]):  # (the test inside: a loop under an `if` would run serially)
            if moving:
                self._kick_drift_bead(i, dt, half_margin)

    @ti.func
    def _kick_drift_bead(self, i, dt, half_margin):
        """v^{n+1/2} = v^n + (dt/2) a^n, x^{n+1} = x^n + dt v^{n+1/2},
        vp = v^{n+1/2} + (dt/2) a^n (same for w, wp), for bead i.

        Sets rebuild when a bead has moved so far that the lists may miss a contact of the
        coming kick window: |x - x_ref| + |vp| dt/2 > margin/2 (a pair left out at the build
        was at least margin apart; while every bead stays under the bound, its gap exceeds
        (|vp_a| + |vp_b|) dt/2, more than it can close within the window). On a periodic axis the
        new position is wrapped into [0, L) (x <- x - L floor(x/L)) and the move is taken to the
        nearest image.
        """
        dv = 0.5 * dt * self.f[i] * self.inv_mass[i]
        dw = 0.5 * dt * self.t[i] * self.inv_inertia[i]
        self.v[i] += dv
        self.w[i] += dw
        xn = self.x[i] + dt * self.v[i]
        if ti.static(self.has_periodic):
            box = self.box[None]
            for a in ti.static(range(2)):
                if self.per_on[a]:
                    xn[a] -= box[a] * ti.floor(xn[a] / box[a])
                    # a division that is not correctly rounded (fast math on a GPU)
                    # can leave x one ulp outside [0, L): fold it back
                    if xn[a] < 0.0:
                        xn[a] += box[a]
                    if xn[a] >= box[a]:
                        xn[a] -= box[a]
        self.x[i] = xn
        self.vp[i] = self.v[i] + dv
        self.wp[i] = self.w[i] + dw
        move = self.nearest_image(self.x[i] - self.x_ref[i])
        vp2 = self.vp[i].dot(self.vp[i])
        allowed = half_margin * (1.0 - 1e-6)  # strictly inside: no tie decides a contact
        if vp2 > 0.0:
            allowed -= 0.5 * dt * ti.sqrt(vp2)
        if allowed < 0.0 or move.dot(move) > allowed * allowed:
            self.rebuild[None] = 1

    @ti.kernel
    def build_neighbours(self):
        """Half Verlet lists: every j with pid_j > pid_i and |x_i - x_j| < R_i + R_j + margin,
        ordered by pid; then the reverse lists (who lists i), ordered by the owner's pid.

        The order by partner pid makes each bead's force sum independent of
        when the lists were built and of the memory order. Beads taken out of the run
        (radius 0, park_escaped) are listed with nobody. The stamps restart at each build.
        Each new entry takes its pair's tangential displacement from the owner's slots
        (history_to_slots() must have run since the last force evaluation; zero when none).
        Reads x, radius, inv_mass, pid, cells, hist_n, hist_pid, hist_dt; writes nbr_n, nbr, own_start,
        pair_j, pair_owner, pair_dt, pair_sm, rpos, rev_n, rev_fill, rev_start, bead_block, rev,
        inbox_stamp, stamp, x_ref, rebuild, flags.
        """
        g = self.grid[None]
        extra = self.margin[None]
        NB = ti.static(self.max_neighbours)
        P = ti.static(self.pair_capacity)
        n = self.n[None]
        for i in range(n):
            self.rev_n[i] = 0
            self.rev_fill[i] = 0
        for i in range(n):
            xi, ri, pi = self.x[i], self.radius[i], self.pid[i]
            cc = self.cell_coords(xi)
            cnt = 0
            for dz in range(-1, 2):
                for dy in range(-1, 2):
                    for dx in range(-1, 2):
                        nx_, ny_, nz_ = cc[0] + dx, cc[1] + dy, cc[2] + dz
                        if ti.static(self.has_periodic):
                            if self.per_on[0]:
                                nx_ = (nx_ + g[0]) % g[0]
                            if self.per_on[1]:
                                ny_ = (ny_ + g[1]) % g[1]
                        if 0 <= nx_ < g[0] and 0 <= ny_ < g[1] and 0 <= nz_ < g[2] and ri > 0.0:
                            c = self.cell_index(ti.Vector([nx_, ny_, nz_]))
                            # each cell's beads are in pid order (bin()): walk down from the
                            # highest and stop at the first pid not above i's
                            k = self.cell_start[c + 1] - 1
                            while k >= self.cell_start[c]:
                                j = self.cell_list[k]
                                if self.pid[j] <= pi:
                                    break
                                if self.radius[j] > 0.0:
                                    d = self.nearest_image(xi - self.x[j])
                                    reach = ri + self.radius[j] + extra
                                    if d.dot(d) < reach * reach:
                                        if cnt < NB:
                                            self.nbr[i, cnt] = j
                                            cnt += 1
                                        else:
                                            ti.atomic_min(self.flags[F_NEIGHBOURS], self.pid[i])
                                k -= 1
            for a in range(1, cnt):
                item = self.nbr[i, a]
                key = self.pid[item]
                m = a - 1
                while m >= 0 and self.pid[self.nbr[i, m]] > key:
                    self.nbr[i, m + 1] = self.nbr[i, m]
                    m -= 1
                self.nbr[i, m + 1] = item
            self.nbr_n[i] = cnt
            self.x_ref[i] = xi
        self._exclusive_scan(self.nbr_n, self.own_start, self.bead_block, n)
        if self.own_start[n] > P:
            ti.atomic_min(self.flags[F_NEIGHBOURS], -1)  # the pair store is full
        for i in range(n):
            # the row packed, each entry with the pair's history from the owner's slots
            p = self.pid[i]
            h_n = self.hist_n[p]
            a0 = self.own_start[i]
            for k in range(self.nbr_n[i]):
                e = a0 + k
                if e < P:
                    j = self.nbr[i, k]
                    q = self.pid[j]
                    d_old = ti.Vector([0.0, 0.0, 0.0])
                    for u in range(h_n):
                        if self.hist_pid[p, u] == q:
                            d_old = self.hist_dt[p, u]
                    self.pair_j[e] = j
                    self.pair_owner[e] = i
                    self.pair_dt[e] = d_old
                    self.pair_sm[e] = ti.rsqrt(self.inv_mass[i] + self.inv_mass[j])
                    ti.atomic_add(self.rev_n[j], 1)
        self._exclusive_scan(self.rev_n, self.rev_start, self.bead_block, n)
        for i in range(n):
            e0, e1 = self.own_entries(i)
            for e in range(e0, e1):
                j = self.pair_j[e]
                r = self.rev_start[j] + ti.atomic_add(self.rev_fill[j], 1)  # order varies; sorted below
                self.rev[r] = e
        for j in range(n):
            a0 = self.rev_start[j]
            a1 = ti.min(a0 + self.rev_n[j], P)
            for a in range(a0 + 1, a1):
                item = self.rev[a]
                key = self.pid[self.pair_owner[item]]
                m = a - 1
                while m >= a0 and self.pid[self.pair_owner[self.rev[m]]] > key:
                    self.rev[m + 1] = self.rev[m]
                    m -= 1
                self.rev[m + 1] = item
            for a in range(a0, a1):
                self.rpos[self.rev[a]] = a
                self.inbox_stamp[a] = 0
        self.stamp[None] = 0  # forces() stamps from 1: no entry of an older list can match
        self.rebuild[None] = 0

    def rebuild_lists(self):
        self.sync_history()
        self.bin()
        self.build_neighbours()
        self.hist_in_lists = True
        self.builds += 1
        self.since_build = 0

    def sync_history(self):
        """Bring the slots (hist_n, hist_pid, hist_dt, by pid) up to date with the history held
        in the list entries; needed before the lists are rebuilt, the beads reordered or the
        state read."""
        if self.hist_in_lists:
            self.history_to_slots()

    @ti.kernel
    def history_to_slots(self):
        """Each owner's pairs with a tangential displacement into its slots, in partner-pid
        order (the list order), the free slots cleared; more than `slots` of them sets the
        overflow flag.
        A zero displacement is no history (the law treats both alike).
        Reads own_start, pair_j, pair_dt, pid; writes hist_n, hist_pid, hist_dt, flags."""
        S = ti.static(self.slots)
        for i in range(self.n[None]):
            p = self.pid[i]
            h = 0
            e0, e1 = self.own_entries(i)
            for e in range(e0, e1):
                d_t = self.pair_dt[e]
                if d_t.dot(d_t) > 0.0:
                    if h < S:
                        self.hist_pid[p, h] = self.pid[self.pair_j[e]]
                        self.hist_dt[p, h] = d_t
                        h += 1
                    else:
                        ti.atomic_min(self.flags[F_OVERFLOW], p)
            # the slots freed cleared (those past the old count are clear already), so the
            # slots are a function of the history alone
            for u in range(h, self.hist_n[p]):
                self.hist_pid[p, u] = -1
                self.hist_dt[p, u] = ti.Vector([0.0, 0.0, 0.0])
            self.hist_n[p] = h

    def adapt_margin(self):
        """Choose the list margin for the coming build from how long the last lists lasted.

        A wide margin lists more pairs (every step walks them); a narrow one is outlived sooner
        (every build costs about as much as a few dozen steps). Lists outlived within
        MARGIN_SHORT steps widen it by MARGIN_STEP, lists that lasted past MARGIN_LONG narrow
        it, within [LIST_MARGIN_MIN, LIST_MARGIN] d_min (the cells are sized for the widest).
        The forces do not depend on the margin (every pair that can touch within the window is
        listed, whatever the margin), so this changes the speed only, never the bits.
        """
        lo, hi = self.margin_range
        m = self.margin_now
        if self.since_build < MARGIN_SHORT:
            m = min(hi, m * MARGIN_STEP)
        elif self.since_build > MARGIN_LONG:
            m = max(lo, m / MARGIN_STEP)
        if m != self.margin_now:
            self.margin_now = m
            self.margin[None] = m

    def step(self, dt: float):
        """One DEM step (after the first force evaluation)."""
        body = self.body
        self.kick_drift(dt)
        if body is not None:
            body.kick_drift(dt)
        self._lists_for_step()
        self.forces(dt, 1)  # with the beads' second half kick
        if body is not None:
            self.intruder_contacts(dt)
            body.kick(dt)

    def advance(self, dt: float, k: int):
        """k steps, the same arithmetic as k calls of step() (the same bits), fused: the first
        half kick and drift of each step after the first are taken by the previous step's
        force kernel (forces(dt, 2)), so each step sweeps the beads once less and launches
        one parallel loop less. Between the calls of a run nothing may read or change the
        beads (the state is mid-step there); after it, the state is that of step(). For a
        DEM without an intruder (whose kicks sit between the bead kicks)."""
        if self.body is not None:
            raise ValueError("advance() fuses the bead kicks: with an intruder, call step()")
        if k <= 0:
            return
        self.kick_drift(dt)
        for s in range(k):
            self._lists_for_step()
            self.forces(dt, 2 if s < k - 1 else 1)

    def _lists_for_step(self):
        """After the drift: the lists rebuilt when kick_drift flagged a bead that moved too far
        for them (one integer read back per step)."""
        if self.rebuild[None]:
            self.adapt_margin()
            self.rebuild_lists()
        self.since_build += 1

    @ti.kernel
    def predict_static(self):
        """vp = v, wp = w: the prediction at the initial instant (and for fixed beds)."""
        for i in range(self.n[None]):
            self.vp[i] = self.v[i]
            self.wp[i] = self.w[i]

    def prime(self, dt: float):
        """Bin and evaluate forces at the initial state (before the first step).

        The history update inside forces() is the contact's first increment; at
        t = 0 no history exists, so this is done with dt = 0 (no tangential
        displacement accrued, only normal forces and dashpots).
        """
        self.predict_static()
        self.rebuild_lists()
        self.forces(0.0, 0)
        if self.body is not None:
            self.intruder_contacts(0.0)

    def reorder(self):
        """Permute the beads into cell order (new k <- old cell_list[k], from the last bin()).

        The history held in the lists goes to the slots (by pid) first; the lists are then
        stale and the next step rebuilds them.
        """
        self.sync_history()
        self.hist_in_lists = False
        self.permute()

    @ti.func
    def _permute(self, a: ti.template(), tmp: ti.template(), n):
        """a[k] <- a[perm[k]] for k < n, through tmp."""
        for k in range(n):
            tmp[k] = a[self.perm[k]]
        for k in range(n):
            a[k] = tmp[k]

    @ti.kernel
    def permute(self):
        """The permutation of reorder(). Any permutation is valid; this one is spatially local.

        Reads cell_list; writes perm, x, v, w, f, t, radius, mass, inv_mass, inv_inertia, pid,
        wall_dt, wall_mask (and f_ext, int_dt), rebuild. The slots are by pid and do not move.
        """
        n = self.n[None]
        for k in range(n):
            self.perm[k] = self.cell_list[k]
        for a in ti.static((self.x, self.v, self.w, self.f, self.t)):
            self._permute(a, self.tmp_v, n)
        for a in ti.static((self.radius, self.mass, self.inv_mass, self.inv_inertia)):
            self._permute(a, self.tmp_s, n)
        for a in ti.static((self.pid, self.wall_mask)):
            self._permute(a, self.tmp_i, n)
        for wl in ti.static(range(6)):
            for k in range(n):
                self.tmp_v[k] = self.wall_dt[self.perm[k], wl]
            for k in range(n):
                self.wall_dt[k, wl] = self.tmp_v[k]
        if ti.static(self.has_ext):
            self._permute(self.f_ext, self.tmp_v, n)
        if ti.static(self.has_body):
            self._permute(self.int_dt, self.tmp_v, n)
        self.rebuild[None] = 1  # the lists hold memory indices

    @ti.kernel
    def park_escaped(self):
        """Take out of the run the beads that left the box through a face without a wall (ejecta
        over an open top; never through a periodic axis, which has no faces): such a bead gets mass, radius, velocities and forces zero (no
        gravity, contacts, drag, voidage, energy or picture from it any more) and is parked on
        a lattice of pitch 2 d_max from 2 d_max above the top, inside the box's x-y extent (far
        from every bead and wall), in pid order of leaving (serial: deterministic). A bead
        outside through a wall face is left as it is (the escape guard then stops the run).
        Reads x, radius, wall_on, box; writes x, v, w, vp, wp, f, t, mass, radius, inv_mass,
        inv_inertia, hist_n, hist_pid, hist_dt, pair_dt, wall_dt, wall_mask (and f_ext), n_escaped."""
        box = self.box[None]
        ti.loop_config(serialize=True)
        for i in range(self.n[None]):
            xi = self.x[i]
            out = -1
            for a in ti.static(range(3)):
                if xi[a] < 0.0:
                    out = 2 * a
                elif xi[a] > box[a]:
                    out = 2 * a + 1
            if ti.static(self.has_periodic):
                if out >= 0 and out < 4 and self.per_on[out // 2]:
                    out = -1  # a periodic axis has no faces (kick_drift keeps x in [0, L))
            if out >= 0 and self.mass[i] > 0.0 and self.wall_on[out] == 0:
                k = self.n_escaped[None]
                self.n_escaped[None] = k + 1
                s = 2.0 * self.d_max[None]
                nx = ti.max(1, ti.cast((box[0] - 2.0 * s) / s, ti.i32))
                ny = ti.max(1, ti.cast((box[1] - 2.0 * s) / s, ti.i32))
                self.x[i] = ti.Vector([s + (k % nx) * s, s + ((k // nx) % ny) * s,
                                       box[2] + s * (1 + k // (nx * ny))])
                z = ti.Vector([0.0, 0.0, 0.0])
                self.v[i] = z
                self.w[i] = z
                self.vp[i] = z
                self.wp[i] = z
                self.f[i] = z
                self.t[i] = z
                self.mass[i] = 0.0
                self.radius[i] = 0.0
                self.inv_mass[i] = 0.0
                self.inv_inertia[i] = 0.0
                p = self.pid[i]
                for u in range(self.hist_n[p]):  # its history gone from the slots and the lists
                    self.hist_pid[p, u] = -1
                    self.hist_dt[p, u] = z
                self.hist_n[p] = 0
                e0, e1 = self.own_entries(i)
                for e in range(e0, e1):
                    self.pair_dt[e] = z
                for wl in range(6):
                    self.wall_dt[i, wl] = z
                self.wall_mask[i] = 0
                if ti.static(self.has_ext):
                    self.f_ext[i] = z
        self.rebuild[None] = 1

    @ti.kernel
    def check_state(self):
        """NaN/inf and escape guards. Reads x, v, w, pid, mass; writes flags (smallest offending
        pid). Beads taken out (mass 0, park_escaped) are outside the box by design."""
        box = self.box[None]
        for i in range(self.n[None]):
            if not (finite3(self.x[i]) and finite3(self.v[i]) and finite3(self.w[i])):
                ti.atomic_min(self.flags[F_NAN], self.pid[i])
            elif self.mass[i] > 0.0:
                xi = self.x[i]
                if xi[0] < 0.0 or xi[1] < 0.0 or xi[2] < 0.0 or xi[0] > box[0] or xi[1] > box[1] or xi[2] > box[2]:
                    ti.atomic_min(self.flags[F_ESCAPE], self.pid[i])
        if ti.static(self.has_body):
            B = self.body
            X = B.x[None]
            if not (finite3(X) and finite3(B.v[None]) and finite3(B.omega[None])):
                self.flags[F_INTRUDER] = I_NAN
            elif X[0] < 0.0 or X[1] < 0.0 or X[2] < 0.0 or X[0] > box[0] or X[1] > box[1] or X[2] > box[2]:
                self.flags[F_INTRUDER] = I_ESCAPE

    @ti.kernel
    def diagnostics(self):
        """Energy and momentum sums (float atomics: last bits depend on the thread count).

        sums: 0 translational KE, 1 rotational KE, 2 gravitational PE (-m g.x),
        3 elastic energy (normal + tangential springs, bead-bead and bead-wall),
        4..6 linear momentum, 7 max speed.
        Reads x, v, w, mass, radius, own_start, pair_j, pair_dt, wall_dt; writes sums.
        """
        for k in range(12):
            self.sums[k] = 0.0
        grav = self.gravity[None]
        box = self.box[None]
        k_n, k_t = self.law[0, 0], self.law[0, 1]
        wk_n, wk_t = self.law[1, 0], self.law[1, 1]
        for i in range(self.n[None]):
            xi, vi, wi, mi, ri, p = self.x[i], self.v[i], self.w[i], self.mass[i], self.radius[i], self.pid[i]
            self.sums[0] += 0.5 * mi * vi.dot(vi)
            self.sums[1] += 0.5 * 0.4 * mi * ri * ri * wi.dot(wi)
            self.sums[2] += -mi * grav.dot(xi)
            for a in ti.static(range(3)):
                self.sums[4 + a] += mi * vi[a]
            ti.atomic_max(self.sums[7], vi.norm())
            e = 0.0
            e0, e1 = self.own_entries(i)
            for a in range(e0, e1):
                j = self.pair_j[a]
                d = self.nearest_image(xi - self.x[j])
                rsum = ri + self.radius[j]
                dist2 = d.dot(d)
                if dist2 < rsum * rsum:
                    delta = rsum - ti.sqrt(dist2)
                    e += 0.5 * k_n * delta * delta  # the owner's pair (half lists)
                dt_ = self.pair_dt[a]
                e += 0.5 * k_t * dt_.dot(dt_)  # the owner holds the pair's history
            for wl in range(6):
                if self.wall_on[wl] and ri > 0.0:  # (not a bead taken out: park_escaped)
                    axis = wl // 2
                    dist = ti.select(wl % 2 == 0, xi[axis], box[axis] - xi[axis])
                    delta = ri - dist
                    if delta > 0.0:
                        dw = self.wall_dt[i, wl]
                        e += 0.5 * wk_n * delta * delta + 0.5 * wk_t * dw.dot(dw)
            self.sums[3] += e

    # ------------------------------------------------------------ host side
    def read_sums(self) -> dict:
        self.diagnostics()
        s = self.sums.to_numpy()
        return dict(kinetic_translational=s[0], kinetic_rotational=s[1], kinetic_energy=s[0] + s[1],
                    potential_gravity=s[2], elastic_energy=s[3], momentum=s[4:7].copy(), max_speed=s[7])

    def read_flags(self) -> np.ndarray:
        return self.flags.to_numpy()

    def arrays(self, by_pid: bool = True) -> dict:
        """Bead state as numpy arrays (SI), in pid order unless by_pid is False."""
        n = self.n[None]
        out = dict(position=self.x.to_numpy()[:n], velocity=self.v.to_numpy()[:n],
                   angular_velocity=self.w.to_numpy()[:n], radius=self.radius.to_numpy()[:n])
        if by_pid:
            order = np.argsort(self.pid.to_numpy()[:n], kind="stable")
            out = {k: v[order] for k, v in out.items()}
        return out

    def state(self) -> dict:
        """Everything needed to resume bit for bit (memory order kept; the history by pid:
        contact slots per owner, wall and intruder history per bead)."""
        self.sync_history()
        n = self.n[None]
        pid = self.pid.to_numpy()[:n]

        def by_pid(a):
            out = np.empty_like(a)
            out[pid] = a
            return out

        st = dict(x=self.x.to_numpy()[:n], v=self.v.to_numpy()[:n], w=self.w.to_numpy()[:n],
                  f=self.f.to_numpy()[:n], t=self.t.to_numpy()[:n], radius=self.radius.to_numpy()[:n],
                  mass=self.mass.to_numpy()[:n], pid=self.pid.to_numpy()[:n],
                  hist_n=self.hist_n.to_numpy()[:n], hist_pid=self.hist_pid.to_numpy()[:n],
                  hist_dt=self.hist_dt.to_numpy()[:n], wall_dt=by_pid(self.wall_dt.to_numpy()[:n]),
                  vp=self.vp.to_numpy()[:n], wp=self.wp.to_numpy()[:n],
                  max_overlap=np.float64(self.max_overlap[None]), n_escaped=np.int64(self.n_escaped[None]))
        if self.has_ext:
            st["f_ext"] = self.f_ext.to_numpy()[:n]
        if self.body is not None:
            st["int_dt"] = by_pid(self.int_dt.to_numpy()[:n])
            st["int_wall_dt"] = self.int_wall_dt.to_numpy()
            st["int_overlap"] = np.float64(self.int_overlap[None])
            for k, v in self.body.checkpoint().items():
                st[f"intruder_{k}"] = v
        return st

    def set_state(self, st: dict):
        n = int(st["radius"].shape[0])
        self.load(st["x"], st["v"], st["w"], st["radius"], mass=st["mass"], pid=st["pid"])
        pad = self.capacity - n

        def padded(a, fill=0):
            shape = (pad,) + a.shape[1:]
            return np.concatenate([a, np.full(shape, fill, dtype=a.dtype)])

        self.f.from_numpy(padded(st["f"]))
        self.t.from_numpy(padded(st["t"]))
        self.hist_n.from_numpy(padded(st["hist_n"]))
        S = st["hist_pid"].shape[1]
        if S != self.slots:
            raise ValueError(f"checkpoint has {S} history slots, this model {self.slots}")
        free = np.arange(S)[None, :] >= np.asarray(st["hist_n"])[:, None]  # (n, S): slots not in use
        self.hist_pid.from_numpy(padded(np.where(free, -1, st["hist_pid"]).astype(np.int32), -1))
        self.hist_dt.from_numpy(padded(np.where(free[:, :, None], 0.0, st["hist_dt"])))
        pid = np.asarray(st["pid"])
        wall_dt = st["wall_dt"][pid]  # by pid in the checkpoint, by memory index here
        self.wall_dt.from_numpy(padded(wall_dt))
        held = np.any(wall_dt != 0.0, axis=2)  # (n, 6): which walls hold history
        self.wall_mask.from_numpy(padded((held * (1 << np.arange(6))).sum(axis=1).astype(np.int32)))
        self.vp.from_numpy(padded(st["vp"]))
        self.wp.from_numpy(padded(st["wp"]))
        self.max_overlap[None] = float(st["max_overlap"])
        self.n_escaped[None] = int(st.get("n_escaped", 0))
        if self.has_ext and "f_ext" in st:
            self.f_ext.from_numpy(padded(st["f_ext"]))
        if self.body is not None:
            self.int_dt.from_numpy(padded(st["int_dt"][pid]))
            self.int_wall_dt.from_numpy(st["int_wall_dt"])
            self.int_overlap[None] = float(st["int_overlap"])
            self.body.restore({k[len("intruder_"):]: v for k, v in st.items() if k.startswith("intruder_")})
