"""Time integration of the DEM: velocity Verlet (kick-drift-kick) for the beads and their
angular velocities, the fused form of k steps, and the first force evaluation.

Scheme (second order and symplectic for the conservative part; the same half kicks for w):
    v^{n+1/2} = v^n + (dt/2) F^n/m,   x^{n+1} = x^n + dt v^{n+1/2}
    F^{n+1} = F(x^{n+1}, v^{n+1/2}, w^{n+1/2}, d_t)
    v^{n+1} = v^{n+1/2} + (dt/2) F^{n+1}/m
The dashpots and the contact window see the velocities predicted at t^{n+1},
vp = v^{n+1/2} + (dt/2) F^n/m (and wp), which is v(t^{n+1}) + O(dt^2); the tangential
displacement d_t advances with the half-step velocity (laws.spring_dashpot). The drift also
tests the lists' rebuild rule (lists.py) and, on a periodic axis, wraps x into [0, L).

A step (step()): kick_drift, [the intruder's kick-drift], a list build if one was called for,
forces with the second half kick, [the intruder's contacts and kick]. advance(k) runs k steps
with the same arithmetic, the next step's first half kick and drift taken inside the force
kernel (and the intruder's inside its contact sum). prime() evaluates the forces at the initial state with
dt = 0 (no tangential displacement accrued).

Fields: fixed (run-time: 1 for a fixed bed, whose beads never move).
kick_drift reads f, t, inv_mass, inv_inertia, x_ref, allow, margin, fixed, box, per_on; writes v, w,
x, vp, wp, rebuild. predict_static reads v, w; writes vp, wp.
"""

import taichi as ti

from ..layout import allocate
from . import layout
from .constants import REBUILD_FAST, REBUILD_SLOW


class Integration:
    """The DEM's time stepping (a part of :class:`~.solver.DEM`)."""

    def _alloc_integration(self):
        allocate(self, layout.integration_fields())

    def step(self, dt: float):
        """One DEM step (after the first force evaluation): kick_drift, [the intruder's], the
        lists, forces with the beads' second half kick, [the intruder's contact sum with its
        second half kick]; advance(dt, 1)."""
        self.advance(dt, 1)

    def advance(self, dt: float, k: int):
        """k steps, the same arithmetic as k calls of step() (the same bits), fused: the first
        half kick and drift of each step after the first are taken by the previous step's
        force kernel (forces(dt, 2)), and the intruder's after that kernel's contact sum, so
        each step sweeps the beads once less and launches fewer kernels. The reordering is
        exact: the beads' kick and drift read the beads' forces only (the intruder's contacts
        are in them), the intruder's its own forces, and both are done before the next step's
        lists and forces. Between the calls of a run nothing may read or change the state (it
        is mid-step there); after it, the state is that of step()."""
        if k <= 0:
            return
        body = self.body
        self.kick_drift(dt)
        if body is not None:
            body.kick_drift(dt)
        for s in range(k):
            kick = 2 if s < k - 1 else 1
            self._lists_for_step(dt)
            self.forces(dt, kick)

    @ti.kernel
    def predict_static(self):
        """vp = v, wp = w: the prediction at the initial instant (and for fixed beds)."""
        for i in range(self.n[None]):
            self.vp[i] = ti.cast(self.v[i], self.vp.dtype)
            self.wp[i] = ti.cast(self.w[i], self.wp.dtype)

    def prime(self, dt: float):
        """Bin and evaluate forces at the initial state (before the first step).

        The history update inside forces() is the contact's first increment; at
        t = 0 no history exists, so this is done with dt = 0 (no tangential
        displacement accrued, only normal forces and dashpots).
        """
        self.predict_static()
        self.rebuild_lists()
        self.forces(0.0, 0)

    @ti.kernel
    def kick_drift(self, dt: float):
        """Half kick, drift, and the velocity prediction for the dashpots (_kick_drift_bead).

        Reads f, t, inv_mass, inv_inertia, x_ref, allow, margin; writes v, w, x, vp, wp, rebuild.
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

        Sets rebuild (REBUILD_SLOW or _FAST by the bead's allowance: above half_margin, the
        slow one, it is fast) when a bead has moved so far that the lists may miss a contact of
        the coming kick window: |x - x_ref| + |vp| dt/2 > a (its allowance, lists.py: a pair
        left out at the build was at least a_a + a_b apart; while every bead stays under its
        bound, the gap exceeds (|vp_a| + |vp_b|) dt/2, more than it can close within the window). On a periodic axis the
        new position is wrapped into [0, L) (x <- x - L floor(x/L)) and the move is taken to the
        nearest image.
        """
        dv = 0.5 * dt * self.f[i] * self.inv_mass[i]
        dw = 0.5 * dt * self.t[i] * self.inv_inertia[i]
        self.v[i] = ti.cast(self.v[i] + dv, self.v.dtype)  # (the stored velocity drifts x)
        self.w[i] = ti.cast(self.w[i] + dw, self.w.dtype)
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
        self.vp[i] = ti.cast(self.v[i] + dv, self.vp.dtype)
        self.wp[i] = ti.cast(self.w[i] + dw, self.wp.dtype)
        move = self.nearest_image(self.x[i] - self.x_ref[i])
        vp2 = self.vp[i].dot(self.vp[i])
        a_i = self.allow[i]
        allowed = a_i * (1.0 - 1e-6)  # strictly inside: no tie decides a contact
        if vp2 > 0.0:
            allowed -= 0.5 * dt * ti.sqrt(vp2)
        if allowed < 0.0 or move.dot(move) > allowed * allowed:
            ti.atomic_or(self.rebuild[None], REBUILD_FAST if a_i > half_margin else REBUILD_SLOW)
