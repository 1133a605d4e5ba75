"""Neighbour lists and contact history of the DEM: the half Verlet lists with their reverse
lists, the margin they reach beyond contact, and the history slots that carry the tangential
springs across a list build, a reorder and a checkpoint.

Lists. A pair (i, j) is listed once, by the bead of lower pid (its owner), when
|x_i - x_j| < R_i + R_j + a_i + a_j (a: each bead's allowance, below), its partners in pid
order (build_neighbours, from the cells of bin(): the cells within R_i + R_max + a_i + a_max
of x_i, the largest radius and allowance of the build; the 27 around its own unless fast beads
reach farther). The rows are packed (CSR):
i's pairs are the entries e in [own_start[i], own_start[i + 1]), each with its partner
pair_j[e], its inbox position rpos[e], the pair's tangential displacement pair_dt[e] (zero: no
history) and sqrt(m_eff) pair_sm[e]. The reverse lists tell each bead j which owners list it:
rev[rev_start[j] : + rev_n[j]], in owner-pid order; forces() leaves the partner's share of a
pair in contact in inbox[rpos[e]], and the partner adds its inbox in that order and clears it
(the inbox is zero between calls; a build clears it too). The order by pid makes each bead's
force sum independent of when the lists were built and of the memory order.

Rebuild rule. Each build records x_ref and each bead's allowance allow = a; kick_drift sets
`rebuild` when a bead has moved so far that a pair left out (at least a_i + a_j apart at the
build) could touch within the coming kick window: |x - x_ref| + |vp| dt/2 > a. The slow
allowance is half the margin, which adapt_margin() chooses for each build within
[LIST_MARGIN_MIN, LIST_MARGIN] d_min from how long the last lists lasted and what ended them.
Fast beads, those that would move the slow allowance within FAST_STEPS steps at their speed
and acceleration (|vp| tau + |F/m| tau^2 / 2, tau = FAST_STEPS dt), get FAST_ALLOWANCE d_min: in an
impact the beads around the intruder move at up to its speed while the rest of the bed barely
moves, and one allowance for all is outlived by the splash within ~10 steps while it lists
every pair of the bed 0.3 d_min wide. Crater scene, steps 300-700 (the impact): one margin for
all, lists lasting 11.1 steps at 5.11 pairs per bead; with fast beads (11-19% of the bed),
20.0 steps at 4.48 pairs per bead. Without a periodic axis only (a wrapped search visits
three cells along it), and for d_max <= FAST_SIZES d_min (the rows' capacity). The forces do
not depend on the allowances (every pair that can touch within the window is listed), so they
change the speed only, never the bits; but a fast bead's row is longer, so a bed near a row's
capacity (NEIGHBOURS) may stop with the list-overflow message where slow allowances would not.

History. Between builds a pair's tangential displacement d_t lives in the owner's list entry
(the partner holds no copy; its d_t is the negative), read and rewritten in sequence by the
force loop. The lists hold memory indices, so before they are rebuilt, the beads reordered or
the state read, the history goes to per-owner slots stored by the bead's persistent id pid:
hist_n[p] entries (hist_pid[p, u] partner pid, hist_dt[p, u] d_t), in partner-pid order, the
slots past hist_n clear; the new lists take it back from there. A bead that owns more contacts
than slots sets F_OVERFLOW and stops the run. hist_in_lists (host) says whether the list
entries hold the history (then the slots are stale).

Fields: nbr_n, nbr (the build's unpacked rows), own_start, pair_j, pair_owner, rpos, pair_dt,
pair_sm, rev_n, rev_fill, rev_start, bead_block, rev, inbox, x_ref, allow, r_big, a_big,
rebuild (bits: REBUILD_SLOW, _FAST, _ASKED), margin; hist_n, hist_pid, hist_dt.
build_neighbours reads x, vp, f, radius, inv_mass, pid, margin, the cells, hist_n, hist_pid,
hist_dt; writes the list fields, allow, r_big, a_big, x_ref, rebuild, flags. history_to_slots reads own_start, pair_j, pair_dt, pid;
writes hist_n, hist_pid, hist_dt, flags.
"""

import taichi as ti

from ..layout import allocate
from . import layout
from .cells import collect
from .constants import (FAST_ALLOWANCE, FAST_SIZES, FAST_STEPS, LIST_MARGIN, LIST_MARGIN_MIN, MARGIN_LONG,
                        MARGIN_SHORT, MARGIN_STEP, PAIRS_PER_BEAD, REBUILD_FAST, REBUILD_SLOW)
from .guards import F_NEIGHBOURS, F_OVERFLOW


class NeighbourLists:
    """The neighbour lists and history slots of the DEM (a part of :class:`~.solver.DEM`)."""

    def _alloc_lists(self, N, S, NB):
        # contact history between list builds: with the list entry (pair_dt); across a build, a
        # reorder and in checkpoints: per owner, by pid (the slots hist_*); half lists: bead i
        # lists the partners of higher pid (it owns those pairs), first in a row nbr[i, :nbr_n[i]]
        # (the build's scratch), then packed (CSR, what the force loop walks; module docstring)
        allocate(self, layout.list_fields(N, S, NB, self.scan_sizes))
        self.hist_in_lists = False  # host: pair_dt holds the history (the slots are stale)
        self.pair_capacity = N * PAIRS_PER_BEAD
        self.bead_block = collect(self, "bead_block", len(self.scan_sizes))  # the scans' scratch
        self.builds = 0
        self.since_build = 0  # DEM steps since the last list build
        self.margin_range = (0.0, 0.0)
        self.margin_now = 0.0
        self.fast_allowance = 0.0

    def _configure_lists(self, d_min, d_max, periodic=False):
        """The margin's range for beads of diameters d_min to d_max, the first lists the widest;
        the fast beads' allowance: none with a periodic axis (a wrapped search visits at most
        three cells along it, so no pair may reach farther than a cell) or with d_max above
        FAST_SIZES d_min (a large bead among small ones would list too many)."""
        self.margin_range = (LIST_MARGIN_MIN * d_min, LIST_MARGIN * d_min)
        self.margin_now = self.margin_range[1]
        fast = not periodic and d_max <= FAST_SIZES * d_min
        self.fast_allowance = FAST_ALLOWANCE * d_min if fast else 0.0
        self.margin[None] = self.margin_now

    @ti.func
    def own_entries(self, i):
        """Bead i's packed own list: the entries e in [a, b) (capped at the pair store's size,
        so a store that overflowed at the build is never read past its end)."""
        return self.own_start[i], ti.min(self.own_start[i + 1], self.pair_capacity)

    @ti.kernel
    def build_neighbours(self, a_fast: float, tau: float):
        """Half Verlet lists: every j with pid_j > pid_i and |x_i - x_j| < R_i + R_j + a_i + a_j,
        ordered by pid; then the reverse lists (who lists i), ordered by the owner's pid.

        The allowances a_i first: a_fast for a bead that would move more than the slow one
        (half the margin) within tau at its speed and acceleration, |vp| tau + |F/m| tau^2/2,
        half the margin for the others (and for all with tau = 0).

        The order by partner pid makes each bead's force sum independent of
        when the lists were built and of the memory order. Beads taken out of the run
        (radius 0, park_escaped) are listed with nobody. The inbox is cleared.
        Each new entry takes its pair's tangential displacement from the owner's slots
        (history_to_slots() must have run since the last force evaluation; zero when none).
        Reads x, vp, f, radius, inv_mass, pid, margin, cells, hist_n, hist_pid, hist_dt;
        writes allow, r_big, a_big, nbr_n, nbr, own_start, pair_j, pair_owner, pair_dt, pair_sm, rpos, rev_n,
        rev_fill, rev_start, bead_block, rev, inbox, x_ref, rebuild, flags.
        """
        g = self.grid[None]
        a_slow = 0.5 * self.margin[None]
        NB = ti.static(self.max_neighbours)
        P = ti.static(self.pair_capacity)
        n = self.n[None]
        self.r_big[None] = 0.0
        self.a_big[None] = 0.0
        for i in range(n):
            self.rev_n[i] = 0
            self.rev_fill[i] = 0
            a_i = a_slow
            if tau > 0.0:  # how far the bead would go in FAST_STEPS steps at its speed and acceleration
                vp, fi = self.vp[i], self.f[i]
                go = ti.sqrt(vp.dot(vp)) * tau + 0.5 * ti.sqrt(fi.dot(fi)) * self.inv_mass[i] * tau * tau
                if go > a_slow:
                    a_i = a_fast
            self.allow[i] = a_i
            ti.atomic_max(self.r_big[None], self.radius[i])  # (the beads' own, whatever d_max says)
            ti.atomic_max(self.a_big[None], a_i)
        r_max, a_max = self.r_big[None], self.a_big[None]
        f = self.fast_axis[None]  # one-hot: the axis along which cells are consecutive
        gf = g.dot(f)
        fa = 0 * f[0] + 1 * f[1] + 2 * f[2]
        s1 = 1 if fa == 0 else 0  # the two other axes, s1 < s2
        s2 = 1 if fa == 2 else 2
        wrap = ti.Vector([0, 0, 0])
        if ti.static(self.has_periodic):
            wrap = ti.Vector([self.per_on[0], self.per_on[1], 0])
        wrap_f = wrap.dot(f)
        for i in range(n):
            xi, ri, pi, a_i = self.x[i], self.radius[i], self.pid[i], self.allow[i]
            cnt = 0
            # the cells within the farthest reach of i's pairs (R_i + R_max + a_i + a_max: 27
            # cells around i's at most, unless fast beads reach farther), as columns along
            # the fast axis: a column's cells are consecutive in the cell order, so (without a
            # wrap along the fast axis) their beads are one range of cell_list; the row is
            # sorted by pid below, so the order of the search does not matter
            far = ri + r_max + a_i + a_max
            lo, hi = self.cell_span(xi - far, wrap), self.cell_span(xi + far, wrap)
            if ti.static(self.has_periodic):  # no pair reaches beyond a cell on a wrapped axis
                hi = ti.select(wrap != 0, ti.min(hi, lo + 2), hi)
            lf, hf = lo.dot(f), hi.dot(f)
            for u0 in range(lo[s1], hi[s1] + 1 if ri > 0.0 else lo[s1]):
                for v0 in range(lo[s2], hi[s2] + 1):
                    u, v = u0, v0
                    if ti.static(self.has_periodic):
                        if wrap[s1]:
                            u = (u + g[s1]) % g[s1]
                        if wrap[s2]:
                            v = (v + g[s2]) % g[s2]
                    q = ti.Vector([0, 0, 0])
                    q[s1] = u
                    q[s2] = v
                    col = self.cell_index(q)  # the column's first cell (fast coordinate 0)
                    for piece in range(hf - lf + 1 if wrap_f else 1):
                        c0, c1 = lf, hf
                        if wrap_f:  # one cell per piece, wrapped (at most three distinct cells)
                            c0 = (lf + piece + gf) % gf
                            c1 = c0
                        for k in range(self.cell_start[col + c0], self.cell_start[col + c1 + 1]):
                            j = self.cell_list[k]
                            if self.pid[j] > pi and self.radius[j] > 0.0:
                                d = self.nearest_image(xi - self.x[j])
                                reach = ri + self.radius[j] + a_i + self.allow[j]
                                if d.dot(d) < reach * reach:
                                    if cnt < NB:
                                        self.nbr[i, cnt] = j
                                        cnt += 1
                                    else:
                                        ti.atomic_min(self.flags[F_NEIGHBOURS], self.pid[i])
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
                    self.pair_dt[e] = ti.cast(d_old, self.pair_dt.dtype)
                    self.pair_sm[e] = ti.cast(ti.rsqrt(self.inv_mass[i] + self.inv_mass[j]), self.pair_sm.dtype)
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
                self.inbox[a] = ti.Vector.zero(self.inbox.dtype, 6)  # (forces() keeps it zero)
        self.rebuild[None] = 0

    def rebuild_lists(self, dt: float = 0.0):
        """Sync the history to the slots, bin, build the lists; dt > 0: with the fast beads of a
        step of dt (FAST_STEPS steps ahead), dt = 0: every bead with the slow allowance."""
        self.sync_history()
        self.bin()
        a_slow = 0.5 * self.margin_now
        fast = dt > 0.0 and self.fast_allowance > a_slow
        self.build_neighbours(self.fast_allowance if fast else a_slow, FAST_STEPS * dt if fast else 0.0)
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
                self.hist_dt[p, u] = ti.Vector.zero(self.hist_dt.dtype, 3)
            self.hist_n[p] = h

    def adapt_margin(self, why: int = REBUILD_SLOW):
        """Choose the list margin (twice the slow allowance) for the coming build from how long
        the last lists lasted and what ended them (why: the rebuild bits).

        A wide margin lists more pairs (every step walks them); a narrow one is outlived sooner
        (every build costs about as much as a few dozen steps). Lists a slow bead outlived
        within MARGIN_SHORT steps widen it by MARGIN_STEP; lists a fast bead outlived first, or
        that lasted past MARGIN_LONG, narrow it (a fast bead's allowance does not depend on
        it; a narrower margin lists fewer pairs and calls more beads fast); within
        [LIST_MARGIN_MIN, LIST_MARGIN] d_min (the cells are sized for the widest).
        The forces do not depend on the margin (every pair that can touch within the window is
        listed, whatever the margin), so this changes the speed only, never the bits.
        """
        lo, hi = self.margin_range
        m = self.margin_now
        if why & REBUILD_SLOW and self.since_build < MARGIN_SHORT:
            m = min(hi, m * MARGIN_STEP)
        elif (why & REBUILD_FAST and not why & REBUILD_SLOW) or self.since_build > MARGIN_LONG:
            m = max(lo, m / MARGIN_STEP)
        if m != self.margin_now:
            self.margin_now = m
            self.margin[None] = m

    def _lists_for_step(self, dt: float):
        """After the drift: the lists rebuilt when kick_drift flagged a bead that moved too far
        for them, or a rebuild was asked for (one integer read back per step)."""
        why = self.rebuild[None]
        if why:
            self.adapt_margin(why)
            self.rebuild_lists(dt)
        self.since_build += 1
