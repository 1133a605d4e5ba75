"""Forces of the DEM: bead-bead contacts, the box walls, gravity, the gas's force, and the
contacts with the intruder and their fixed-order sum.

Equations (Xu et al. 2013, Eqs. 1-4): m_a dv_a/dt = m_a g + F_ext,a + sum_b F_ab,
I_a dw_a/dt = sum_b T_ab with I_a = (2/5) m_a R_a^2, and the spring-dashpot law with
Cundall-Strack tangential history of :mod:`.laws` for every contact: bead-bead with
m_eff = (1/m_a + 1/m_b)^-1, bead-wall (a plane at 0 or L of each face with a wall) with
m_eff = m_a, bead-intruder with R_b = R_I and m_eff = (1/m_a + 1/m_I)^-1, intruder-wall with
m_eff = m_I. The law is evaluated over the coming kick window (laws.contact_window), so pairs
within `skin` of contact are tested too.

Fixed-order sum (forces(), two passes). Pass 1, each bead: gravity, its own pairs (the
partners of higher pid, in pid order; the law evaluated once per pair), the walls, the
intruder and f_ext; the partner's share of each own contact, (-F, (R_j n) x (-F_t)), goes to
the partner's inbox. Pass 2, each bead adds its inbox in owner-pid order and clears what it
read. So each bead's sum has a fixed order: the same bits for any thread count, memory order
or list margin, without float atomics, and F_j = -F_i exactly. Float atomics are used only for
diagnostics (the maximum overlap).

The inbox is zero outside forces() (list builds clear it, pass 2 clears every entry it reads),
so pass 1 writes only the contacts' entries and pass 2 adds all of a bead's entries without a
test: an entry of a pair that did not touch is +0.0, and x + 0.0 = x for every x but -0.0,
which these sums never hold (a sum is -0.0 only when both terms are, and each starts at m g,
the torque at +0.0; only a gravity component given as -0.0 would start at -0.0). So this gives
the bits of adding the contacts alone. Measured paired on the crater bed, the whole forces()
call is about 1.1x faster than with a test that skips the zero entries (a branch that half
the entries take either way), and the zeroed inbox holds 64 bytes a bead less than a stamp
per entry would.

Intruder (only when the DEM is built with one; nothing is allocated or compiled otherwise).
Each bead tests its distance to the intruder's centre in pass 1 and, in contact, keeps its own
history int_dt (by memory index, permuted with the beads: a bead touches one intruder) and
writes the reaction (-F, and the torque (R_I n) x (-F_t) about the intruder's centre) to
c_f, c_t. After pass 2, forces() sums those in fixed blocks of memory indices, level by level
(reduce_blocks: one level on the CPU, two on a GPU), and the last level on one thread, so
F_contact is a reduction in a fixed order (the same bits for any thread count), and adds the
intruder-wall contacts (_intruder_contacts, in the same launch: as a kernel of its own, its
launch cost about as much as the sum on the CPU).

Fields: wall_dt, wall_mask (bead-wall history by memory index; bit wl of wall_mask: wall_dt[i,
wl] may be nonzero), gravity, wall_on, law, skin (run-time values); int_dt, c_on, c_f, c_t,
blk_f, blk_t, int_wall_dt, int_overlap (with an intruder).
forces reads x, v, w, vp, wp, radius, mass, inv_mass, pid, own_start, pair_j, rpos, pair_dt,
pair_sm, wall_dt, wall_mask, rev_start, rev_n, inbox (and f_ext, the intruder's
state, int_dt, c_on); writes pair_dt, inbox, f, t, wall_dt, wall_mask, max_overlap, flags
(and int_dt, c_on, c_f, c_t; v, w with a kick, see forces()); with an intruder, its contact
sum also reads the intruder's x, v, w, vp, wp, int_wall_dt, box, wall_on (and f_fluid, t_fluid
with a kick) and writes blk_f, blk_t, int_wall_dt, the intruder's f_contact, t_contact,
int_overlap, flags (and its v, w, x, vp, wp with a kick).
"""

import taichi as ti

from .guards import F_INTRUDER, F_OVERFLOW, F_OVERLAP, I_OVERLAP
from .laws import damping_coefficients, spring_dashpot

from ..layout import allocate, on_cpu
from . import constants, layout
from .cells import collect


class Forces:
    """The force kernels of the DEM (a part of :class:`~.solver.DEM`)."""

    def _alloc_forces(self, N, body, reduce_blocks=None):
        # wall_dt: bead-wall history by memory index (permuted with the beads), wall_mask bit wl:
        # wall_dt[i, wl] may be nonzero; law[pair type: 0 bead-bead, 1 bead-wall, 2 bead-intruder,
        # 3 intruder-wall][k_n, k_t, c_n, c_t, friction]; skin: the gap within which a contact may
        # start inside a step; int_dt, c_on: bead-intruder history and contact (memory index);
        # blk_f, blk_t: the contact sum's partial sums, level by level (reduce_blocks: the
        # block sizes; None: constants.REDUCE_BLOCKS_CPU or _GPU by arch)
        if reduce_blocks is None:
            cpu = on_cpu()
            reduce_blocks = constants.REDUCE_BLOCKS_CPU if cpu else constants.REDUCE_BLOCKS_GPU
        self.reduce_blocks = tuple(int(b) for b in reduce_blocks)
        allocate(self, layout.force_fields(N, body is not None, self.reduce_blocks))
        if body is not None:
            self.blk_f = collect(self, "blk_f", len(self.reduce_blocks))
            self.blk_t = collect(self, "blk_t", len(self.reduce_blocks))

    @ti.kernel
    def forces(self, dt: float, kick: ti.i32):
        """Contact, wall, gravity (and external) forces and torques, in two passes.

        Pass 1, over all beads: F_i = m_i g + own pairs (partners of higher pid, in pid
        order; the law evaluated once per pair) + walls (+ intruder, + external); the
        partner's share of each own pair in contact, (-F, (R_j n) x (-F_t)), goes to the
        partner's inbox. Pass 2: each bead adds its inbox entries in owner-pid order (+0.0
        for a pair that did not touch) and clears them (the inbox is zero between calls),
        and with kick >= 1 takes the second half kick, v += (dt/2) F/m, w += (dt/2) T/I
        (fixed beds excepted); with kick = 2
        also the next step's first half kick and drift (_kick_drift_bead: see advance()).
        Each bead's sum has a fixed order, so the bits do not depend on the thread count
        or the memory order, and F_j = -F_i exactly (momentum to round-off).

        Each own entry's tangential displacement is read and rewritten in place (zero when
        the pair does not touch); more own contacts than history slots set the overflow flag.
        With an intruder, its contact sum follows, and with kick >= 1 its kicks
        (_intruder_contacts).

        Reads x, v, w, vp, wp, radius, mass, inv_mass, pid, own_start, pair_j, rpos, pair_dt, pair_sm,
        wall_dt, wall_mask, rev_start, rev_n, inbox (and x_ref, allow, margin with kick = 2);
        writes pair_dt, inbox, f, t (and v, w with kick; x, vp, wp, rebuild
        with kick = 2), wall_dt, wall_mask, max_overlap, flags.
        """
        grav = self.gravity[None]
        box = self.box[None]
        S = ti.static(self.slots)
        P = ti.static(self.pair_capacity)
        k_n, k_t, c_n, c_t, friction = (self.law[0, 0], self.law[0, 1], self.law[0, 2],
                                  self.law[0, 3], self.law[0, 4])
        wk_n, wk_t, wc_n, wc_t, wfriction = (self.law[1, 0], self.law[1, 1], self.law[1, 2],
                                       self.law[1, 3], self.law[1, 4])
        limit = self.overlap_limit[None]
        skin = self.skin[None]
        eta_n0, eta_t0 = damping_coefficients(c_n, c_t, k_n, k_t, 1.0)  # per sqrt(kg)
        weta_n0, weta_t0 = damping_coefficients(wc_n, wc_t, wk_n, wk_t, 1.0)
        for i in range(self.n[None]):  # pass 1
            xi, vi, wi = self.x[i], ti.cast(self.v[i], float), ti.cast(self.w[i], float)
            vpi, wpi = ti.cast(self.vp[i], float), ti.cast(self.wp[i], float)
            ri, mi, p = self.radius[i], self.mass[i], self.pid[i]
            inv_mi = self.inv_mass[i]
            fi = mi * grav
            ti_ = ti.Vector([0.0, 0.0, 0.0])
            touching = 0
            worst = 0.0
            e0, e1 = self.own_entries(i)
            for e in range(e0, e1):
                d_old = ti.cast(self.pair_dt[e], float)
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
                        delta, nrm, v_half, v_rel, d_old, k_n, k_t, eta_n, eta_t, friction, dt)
                    if phi > 0.0:
                        self.pair_dt[e] = ti.cast(d_c, self.pair_dt.dtype)
                        held = False
                        touching += 1
                        F = f_n * nrm + f_t
                        fi += F
                        ti_ += (-ri * nrm).cross(f_t)
                        t_j = (rj * nrm).cross(-f_t)
                        r = self.rpos[e]  # (every packed entry has its place: rev holds them all)
                        self.inbox[r] = ti.cast(ti.Vector([-F[0], -F[1], -F[2], t_j[0], t_j[1], t_j[2]]),
                                                self.inbox.dtype)
                        # a pair's overlap counts for both beads; the owner's pid is the smaller
                        worst = ti.max(worst, delta / (2.0 * ti.min(ri, rj)))
                if held:  # the contact ended
                    self.pair_dt[e] = ti.Vector.zero(self.pair_dt.dtype, 3)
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
                            delta, nrm, v_half, v_rel, d_old, wk_n, wk_t, weta_n, weta_t, wfriction, dt)
                        if phi > 0.0:
                            self.wall_dt[i, wl] = ti.cast(d_w, self.wall_dt.dtype)
                            wmask |= bit
                            fi += f_n * nrm + f_t
                            ti_ += (-ri * nrm).cross(f_t)
                            worst = ti.max(worst, delta / (2.0 * ri))
                    if (wall_held & bit) and not (wmask & bit):  # the contact ended
                        self.wall_dt[i, wl] = ti.Vector.zero(self.wall_dt.dtype, 3)
                self.wall_mask[i] = wmask
            elif wall_held != 0:
                for wl in range(6):
                    self.wall_dt[i, wl] = ti.Vector.zero(self.wall_dt.dtype, 3)
                self.wall_mask[i] = 0
            if ti.static(self.has_body):
                f_b, t_b, w_b = self._bead_intruder(i, p, xi, vi, wi, vpi, wpi, ri, inv_mi, skin, dt)
                fi += f_b
                ti_ += t_b
                worst = ti.max(worst, w_b)
            if ti.static(self.has_ext):
                fi += self.f_ext[i]
            self.f[i] = ti.cast(fi, self.f.dtype)
            self.t[i] = ti.cast(ti_, self.t.dtype)
            if worst > self.max_overlap[None]:
                ti.atomic_max(self.max_overlap[None], worst)
            if worst > limit:
                ti.atomic_min(self.flags[F_OVERLAP], p)
        moving = kick != 0 and self.fixed[None] == 0
        half_margin = 0.5 * self.margin[None]
        for i in range(self.n[None]):  # pass 2: the partners' shares, in owner-pid order
            fi = ti.cast(self.f[i], float)
            ti_ = ti.cast(self.t[i], float)
            a0 = self.rev_start[i]
            for a in range(a0, ti.min(a0 + self.rev_n[i], P)):
                c = self.inbox[a]  # (+0.0 for a pair that did not touch: see the module docstring)
                fi += ti.Vector([c[0], c[1], c[2]])
                ti_ += ti.Vector([c[3], c[4], c[5]])
                self.inbox[a] = ti.Vector.zero(self.inbox.dtype, 6)
            self.f[i] = ti.cast(fi, self.f.dtype)
            self.t[i] = ti.cast(ti_, self.t.dtype)
            if moving:
                self.v[i] = ti.cast(self.v[i] + 0.5 * dt * fi * self.inv_mass[i], self.v.dtype)
                self.w[i] = ti.cast(self.w[i] + 0.5 * dt * ti_ * self.inv_inertia[i], self.w.dtype)
                if kick == 2:  # the next step's first half kick and drift (advance())
                    self._kick_drift_bead(i, dt, half_margin)
        if ti.static(self.has_body):
            self._intruder_contacts(dt, kick)

    @ti.func
    def _bead_intruder(self, i, p, xi, vi, wi, vpi, wpi, ri, inv_mi, skin, dt):
        """Contact of bead i (pid p) with the intruder: (force, torque on the bead, overlap
        fraction). Reads int_dt[i], c_on[i] and writes them where they change (most beads never
        touch the intruder); in contact writes c_f[i], c_t[i]."""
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
            v_half = vi - B.v[None] + nrm.cross(ri * wi + RI * B.w[None])
            v_rel = vpi - B.vp[None] + nrm.cross(ri * wpi + RI * B.wp[None])
            f_n, f_t, d_i, phi = spring_dashpot(delta, nrm, v_half, v_rel, ti.cast(self.int_dt[i], float),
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
        # stored only where they change (most beads never touch the intruder)
        d_now = self.int_dt[i]
        if on or d_now.dot(d_now) > 0.0:
            self.int_dt[i] = ti.cast(d_new, self.int_dt.dtype)
        if self.c_on[i] != on:
            self.c_on[i] = on
        return f_b, t_b, worst

    @ti.func
    def _intruder_contacts(self, dt, kick):
        """The end of forces(): F_contact, T_contact on the intruder, the bead reactions
        summed level by level in blocks of reduce_blocks (consecutive memory indices, then
        consecutive blocks), the last level's sums on one thread, plus the intruder-wall
        contacts. With kick >= 1 the intruder's second half kick follows (Intruder.kick), with
        kick = 2 also the next step's first half kick and drift (Intruder.kick_drift;
        DEM.advance), on the same thread.
        Reads c_on, c_f, c_t, body x, v, w, vp, wp, int_wall_dt, box, walls (and with kick the
        body's f_fluid, t_fluid); writes blk_f, blk_t, int_wall_dt, body.f_contact,
        body.t_contact, int_overlap, flags (and with kick the body's v, w; x, vp, wp with
        kick = 2)."""
        m = self.n[None]
        for lev in ti.static(range(len(self.reduce_blocks))):
            size = ti.static(self.reduce_blocks[lev])
            out_f, out_t = ti.static(self.blk_f[lev], self.blk_t[lev])
            nb = (m + size - 1) // size
            for b in range(nb):
                sf = ti.Vector([0.0, 0.0, 0.0])
                st = ti.Vector([0.0, 0.0, 0.0])
                for i in range(b * size, ti.min((b + 1) * size, m)):
                    if ti.static(lev == 0):
                        if self.c_on[i]:
                            sf += self.c_f[i]
                            st += self.c_t[i]
                    else:
                        sf += self.blk_f[lev - 1][i]
                        st += self.blk_t[lev - 1][i]
                out_f[b] = sf
                out_t[b] = st
            m = nb
        last_f, last_t = ti.static(self.blk_f[-1], self.blk_t[-1])
        ti.loop_config(serialize=True)
        for _ in range(1):  # on one thread
            B = self.body
            sf = ti.Vector([0.0, 0.0, 0.0])
            st = ti.Vector([0.0, 0.0, 0.0])
            for b in range(m):
                sf += last_f[b]
                st += last_t[b]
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
                        v_half = B.v[None] + nrm.cross(R * B.w[None])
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
            if kick >= 1:
                B._kick(dt)
            if kick == 2:
                B._kick_drift(dt)
