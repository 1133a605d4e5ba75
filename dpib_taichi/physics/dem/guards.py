"""Guards and diagnostics of the DEM: the failure flags, the NaN/inf and escape checks, the
beads taken out through an open face, and the energy and momentum sums.

Flags. ``flags[k]`` holds the smallest pid of a bead that tripped guard k, BIG when clear,
written with integer atomic minima, so its value does not depend on the thread count:

    F_OVERFLOW    a bead owns more contacts with history than its slots (forces, history_to_slots)
    F_OVERLAP     an overlap / smaller diameter above overlap_limit (forces)
    F_NAN         a non-finite position, velocity or angular velocity (check_state)
    F_ESCAPE      a bead outside the box through a wall face (check_state)
    F_NEIGHBOURS  a bead's list row full (its pid), or the pair store full (-1) (build_neighbours)
    F_INTRUDER    one of the codes I_NAN, I_ESCAPE, I_OVERLAP (check_state, forces)

The run driver reads them every few steps and stops the run on any.

Escapes (park_escaped). A bead outside the box through a face without a wall (ejecta over an
open top) is taken out of the run: mass, radius, velocities and forces zero, parked on a
lattice above the box, its history cleared. Outside through a wall face it stays where it is
and F_ESCAPE stops the run.

Diagnostics (diagnostics, read_sums). Kinetic, gravitational and elastic energy and the linear
momentum, summed with float atomics (their last bits depend on the thread count; they are
written out, never fed back into the dynamics).

Fields: overlap_limit, d_max (run-time values), max_overlap, flags, n_escaped, sums, leaving and
n_leaving (the beads park_escaped is taking out).
check_state reads x, v, w, pid, mass, box (and the intruder's x, v, w); writes flags.
park_escaped reads x, radius, mass, pid, wall_on, per_on, box, d_max, own_start; writes x, v, w,
vp, wp, f, t, mass, radius, inv_mass, inv_inertia, hist_n, hist_pid, hist_dt, pair_dt, wall_dt,
wall_mask (and f_ext), n_escaped, leaving, n_leaving, rebuild.
diagnostics reads x, v, w, mass, radius, gravity, box, law, own_start, pair_j, pair_dt,
wall_on, wall_dt, max_overlap, n_escaped; writes sums.
"""

import numpy as np
import taichi as ti

from ..layout import allocate
from . import layout
from .constants import LEAVING_CAPACITY, N_FLAGS, REBUILD_ASKED

BIG = 2 ** 31 - 1

# flag slots: the smallest offending particle id per guard, BIG when clear
F_OVERFLOW, F_OVERLAP, F_NAN, F_ESCAPE, F_NEIGHBOURS, F_INTRUDER = 0, 1, 2, 3, 4, 5
# F_INTRUDER holds one of these codes (BIG when clear)
I_NAN, I_ESCAPE, I_OVERLAP = 0, 1, 2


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


class Guards:
    """The DEM's guards and diagnostics (a part of :class:`~.solver.DEM`)."""

    def _alloc_guards(self):
        allocate(self, layout.guard_fields())  # n_escaped: beads taken out through an open face

    def clear_flags(self):
        for k in range(N_FLAGS):
            self.flags[k] = BIG

    def park_escaped(self):
        """Take out of the run the beads that left the box through a face without a wall (ejecta
        over an open top; never through a periodic axis, which has no faces): such a bead gets
        mass, radius, velocities and forces zero (no gravity, contacts, drag, voidage, energy or
        picture from it any more) and is parked on a lattice of pitch 2 d_max from 2 d_max above
        the top, inside the box's x-y extent (far from every bead and wall), the k-th bead to
        leave at the k-th site, k in memory order (deterministic). A bead outside through a wall
        face is left as it is (the escape guard then stops the run).

        In parallel: the leaving beads are found by all threads at once and listed (up to
        LEAVING_CAPACITY at a time), the short list is put in memory order, and each is parked
        by a thread of its own; the same sites and bits as a serial pass in memory order
        (_park_serial, which also takes a longer list). One read of device memory (the count)."""
        self._list_leaving()
        if self.n_leaving[None] > LEAVING_CAPACITY:
            self._park_serial()
        else:
            self._park_listed()

    @ti.func
    def _leaves(self, i, box) -> ti.i32:
        """1 when bead i (not yet taken out) is outside the box through a face without a wall."""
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
        return ti.select(out >= 0 and self.mass[i] > 0.0 and self.wall_on[ti.max(out, 0)] == 0, 1, 0)

    @ti.func
    def _park(self, i, k, box):
        """Bead i, the k-th to leave, taken out and parked at the k-th site."""
        s = 2.0 * self.d_max[None]
        nx = ti.max(1, ti.cast((box[0] - 2.0 * s) / s, ti.i32))
        ny = ti.max(1, ti.cast((box[1] - 2.0 * s) / s, ti.i32))
        self.x[i] = ti.Vector([s + (k % nx) * s, s + ((k // nx) % ny) * s,
                               box[2] + s * (1 + k // (nx * ny))])
        z = ti.Vector.zero(self.v.dtype, 3)  # (the "low" role: v, w, vp, wp, f, t, the histories)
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

    @ti.kernel
    def _list_leaving(self):
        """leaving[0:n_leaving] = the memory indices of the leaving beads, in any order (as
        many as fit; n_leaving counts them all). Reads x, mass, wall_on, per_on, box; writes
        leaving, n_leaving."""
        box = self.box[None]
        self.n_leaving[None] = 0
        for i in range(self.n[None]):
            if self._leaves(i, box):
                slot = ti.atomic_add(self.n_leaving[None], 1)
                if slot < LEAVING_CAPACITY:
                    self.leaving[slot] = i

    @ti.kernel
    def _park_listed(self):
        """Sort leaving[0:n_leaving] into memory order (insertion sort: a short list), then park
        each. Reads leaving, n_leaving, and what _park reads; writes what _park writes,
        n_escaped, rebuild."""
        m = self.n_leaving[None]
        box = self.box[None]
        base = self.n_escaped[None]
        ti.loop_config(serialize=True)
        for u in range(1, m):
            key = self.leaving[u]
            v = u - 1
            while v >= 0 and self.leaving[v] > key:
                self.leaving[v + 1] = self.leaving[v]
                v -= 1
            self.leaving[v + 1] = key
        for u in range(m):
            self._park(self.leaving[u], base + u, box)
        self.n_escaped[None] = base + m
        self.rebuild[None] |= REBUILD_ASKED

    @ti.kernel
    def _park_serial(self):
        """The serial pass in memory order (the reference of _park_listed, and its stand-in for
        more than LEAVING_CAPACITY beads at once). Reads and writes as _park_listed."""
        box = self.box[None]
        ti.loop_config(serialize=True)
        for i in range(self.n[None]):
            if self._leaves(i, box):
                k = self.n_escaped[None]
                self.n_escaped[None] = k + 1
                self._park(i, k, box)
        self.rebuild[None] |= REBUILD_ASKED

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
            if not (finite3(X) and finite3(B.v[None]) and finite3(B.w[None])):
                self.flags[F_INTRUDER] = I_NAN
            elif X[0] < 0.0 or X[1] < 0.0 or X[2] < 0.0 or X[0] > box[0] or X[1] > box[1] or X[2] > box[2]:
                self.flags[F_INTRUDER] = I_ESCAPE

    @ti.kernel
    def diagnostics(self):
        """Energy and momentum sums (float atomics: last bits depend on the thread count).

        sums: 0 translational KE, 1 rotational KE, 2 gravitational PE (-m g.x),
        3 elastic energy (normal + tangential springs, bead-bead and bead-wall),
        4..6 linear momentum, 7 max speed; with them, so that one read brings every
        diagnostic, 8 max_overlap and 9 n_escaped (a count, exact in a float below 2^24).
        Reads x, v, w, mass, radius, own_start, pair_j, pair_dt, wall_dt, max_overlap,
        n_escaped; writes sums.
        """
        for k in range(12):
            self.sums[k] = 0.0
        self.sums[8] = self.max_overlap[None]
        self.sums[9] = ti.cast(self.n_escaped[None], float)
        grav = self.gravity[None]
        box = self.box[None]
        k_n, k_t = self.law[0, 0], self.law[0, 1]
        wk_n, wk_t = self.law[1, 0], self.law[1, 1]
        for i in range(self.n[None]):
            xi, mi, ri = self.x[i], self.mass[i], self.radius[i]
            vi, wi = ti.cast(self.v[i], float), ti.cast(self.w[i], float)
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
                dt_ = ti.cast(self.pair_dt[a], float)
                e += 0.5 * k_t * dt_.dot(dt_)  # the owner holds the pair's history
            for wl in range(6):
                if self.wall_on[wl] and ri > 0.0:  # (not a bead taken out: park_escaped)
                    axis = wl // 2
                    dist = ti.select(wl % 2 == 0, xi[axis], box[axis] - xi[axis])
                    delta = ri - dist
                    if delta > 0.0:
                        dw = ti.cast(self.wall_dt[i, wl], float)
                        e += 0.5 * wk_n * delta * delta + 0.5 * wk_t * dw.dot(dw)
            self.sums[3] += e

    # ------------------------------------------------------------ host side
    def read_sums(self) -> dict:
        self.diagnostics()
        s = self.sums.to_numpy()
        return dict(kinetic_translational=s[0], kinetic_rotational=s[1], kinetic_energy=s[0] + s[1],
                    potential_gravity=s[2], elastic_energy=s[3], momentum=s[4:7].copy(), max_speed=s[7],
                    max_overlap=float(s[8]), escaped=int(s[9]))

    def read_flags(self) -> np.ndarray:
        return self.flags.to_numpy()
