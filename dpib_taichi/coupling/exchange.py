"""Particle-gas exchange (Xu et al. 2013, Eqs. 7-9): voidage, gas-to-bead interpolation,
bead forces, and spreading of the drag back to the MAC grid, with one kernel both ways.

The kernel: trilinear cloud-in-cell weights
-------------------------------------------
Every transfer between beads and a grid uses the tensor-product hat function on that grid's
own nodes: for a node set with nodes at X_k = (k + o) h along each axis (o = 1/2 for cell
centres, o = 0 along the normal of a face grid), a bead at x has s = x/h - o,
k0 = floor(s), t = s - k0, and weights (1 - t) on node k0 and t on node k0 + 1 per axis;
W = product of the three. The node sets are
    cells          (nx, ny, nz)       eps, p          (voidage, eps and grad p at the bead)
    x-faces        (nx + 1, ny, nz)   u, beta_x, bv_x (dp/dx is formed on these faces and
                                                       reaches the beads through the cells)
    y-faces, z-faces likewise.
Box boundary: a node index outside [0, m - 1] is folded onto the nearest boundary node
(its weight is added there). For cell centres this is the mirror rule: the ghost centre at
-h/2 is the image of the first centre at +h/2 in the wall x = 0. Along a face grid's normal
the boundary faces lie on the box faces, where the gas velocity is prescribed (walls,
inflow plate) or set by the boundary condition, not by the coupled momentum balance; so a
face grid's nodes are folded onto the first and last interior faces (index range
[1, m - 2]; with one cell along that axis no interior face exists and the boundary faces are
used). A bead within half a cell of a wall or of the inflow plate thus feels the gas velocity
of the first interior face, and its whole drag reaction enters the gas there. Without this fold
the share of a bead's drag weighted onto a boundary face would be lost to the boundary: the
beads in the first half cell above the inflow plate would be carried by a drag the gas never
pays for (half a cell of beads out of a bed 8 cells deep: a pressure drop about 6% below the
bed's weight, estimated; tests/validation/test_bed_preparation.py measures the fluidized level).
Consequences: the weights of a bead sum to 1 on every node set (no volume and no momentum is
lost at walls, beads outside the box included), a uniform bead density stays uniform up to the
wall on the cell centres (the folded weight integrates to h like an interior one; the voidage),
and interpolation reproduces linear fields exactly wherever no folding happens (at least half
a cell from the walls across which the nodes are cell centres, one cell from the faces of a
face grid's own normal).

Periodic axes (the grid's ``periodic``, x and/or y): node indices wrap instead of folding,
k -> k mod n_a with n_a the cell count along that axis, on every node set (for a face grid
normal to that axis face n is face 0: the scatter adds into face 0 and then copies it to face
n); weights still sum to 1 and nothing is folded at the seam.

Why CIC and not a wider kernel: with cells >= 3 bead diameters (the paper's ratio) each cell
holds tens of beads, and the hat's 8 nodes keep every scatter at 8 atomics and every gather
at 8 loads; a quadratic B-spline (27 nodes) would smooth eps further (relative shot noise of the
solid fraction sqrt((2/3)^3/N_cell) = 0.54/sqrt(N_cell) for CIC against
sqrt((11/20)^3/N_cell) = 0.41/sqrt(N_cell)) at over three times the scatter cost, with a
wider fold at the walls. The bead volume is treated as concentrated at its
centre (no finite-size correction), consistent with cells several diameters wide.

Equations (V_c = hx hy hz cell volume, V_a = (4/3) pi R_a^3, W_f(a) weight of node f for bead a)
    solid_c  = sum_a V_a W_c(a) / V_c,         eps_c = clamp(1 - solid_c, eps_min, 1)
    u_a      = sum_f u_f W_f(a)  per component on its own face grid;  eps_a = sum_c eps_c W_c(a)
    (grad p)_f = (p_c+ - p_c-)/h on interior faces; a boundary face takes the value of the
               first interior face (linear extrapolation of p: the wall does not switch off
               the hydrostatic and Ergun gradients felt by beads in the first half cell)
    (grad p)_a = sum_c W_c(a) [(grad p)_lo(c) + (grad p)_hi(c)]/2   per component, with the
               cell weights of the voidage and lo(c), hi(c) the cell's two faces along that axis
               (the central difference (p_c+1 - p_c-1)/2h at the centres, interpolated),
    F_p,a      = -V_a (grad p)_a
    beta_a   = 6 pi mu_g R_a F(Re_a, eps_a),   Re_a = 2 R_a rho_g eps_a |u_a - v_a| / mu_g
    F_d,a    = beta_a (u_a - v_a),              f_ext,a = F_d,a + F_p,a
    beta_f   = sum_a beta_a W_f(a) / V_c,       bv_f = sum_a beta_a v_a,c W_f(a) / V_c
and the gas momentum source on face f is s_p,f = bv_f - beta_f u_f (N/m^3), semi-implicit in u.

Momentum: because sum_f W_f(a) = 1 on each face grid,
    sum_a F_d,a = sum_a beta_a (sum_f u_f W_f(a) - v_a) = sum_f (beta_f u_f - bv_f) V_c
             = -sum_f s_p,f V_c,
exactly (to round-off) when u_f and v_a are those used in the same call (:meth:`couple`).
If the gas step then advances u semi-implicitly to u^{n+1}, the gas receives
sum_f (bv_f - beta_f u_f^{n+1}) V_c; calling :meth:`interpolate` and :meth:`drag_frozen`
afterwards gives the beads F_d,a = beta_a (u_a^{n+1} - v_a) with the same beta_a, which is
exactly the opposite (beads not moved in between). Coupling order within a flow step (as in
physics/fluid/flow.py): DEM substeps with f_ext held; eps -> eps_old; :meth:`voidage`;
:meth:`couple` (beta, bv on the faces from the new bead state and u^n); gas step (u^{n+1},
p^{n+1}); :meth:`interpolate` + :meth:`drag_frozen` (f_ext from u^{n+1}, p^{n+1} for the next
DEM substeps; momentum-exact against the source the gas step used).
Boundary faces carry no drag (the fold above): the exchange is exact against the gas
unknowns, in a closed box and through an inflow plate alike.

Pressure: the gas on face f feels -eps_f (grad p)_f V_c (physics/fluid/flow.py, eps_f the mean of
the two cells beside f), and the beads' forces add up to its complement, because they take
(grad p) through the same cell weights that make the solid fraction:
    sum_a F_p,a = -sum_c (sum_a V_a W_c(a)) [(grad p)_lo(c) + (grad p)_hi(c)]/2
                = -sum_c (1 - eps_c) V_c [(grad p)_lo(c) + (grad p)_hi(c)]/2
                = -sum_f (1 - eps_f) (grad p)_f V_c   (+ the boundary faces' halves),
so gas and beads together feel -sum_f (grad p)_f V_c, which telescopes to the box faces: along a
periodic axis it is zero to round-off (benchmarks/momentum_budget.py,
tests/validation/test_periodic.py::test_pressure_forces_of_gas_and_beads_cancel_along_periodic_axes),
and at a wall the wall takes it (the beads' halves on the boundary faces too: a wall face has no
gas momentum equation). It holds on the interior faces while no cell is clamped (eps_c = 1 -
solid_c; a clamped cell gives the gas more eps than the beads leave it). On an open face (p = 0
half a cell out) the gas feels -eps (grad p) with that face's own one-sided gradient
(physics/fluid/flow.py) while the beads' half takes the copied interior one: the open face's
budget is not -(grad p)_f V_c (negligible while the beads stay below the freeboard).
Interpolating the face gradients with the face weights instead (as the drag's) left gas and
beads a net pressure force of the order of the beads' own in a loose cloud, and the total
momentum drifting by ~3% of the gas's in 40 flow steps. With these weights and the gas momentum
equation in conservative form (physics/fluid/flow.py) gas and beads balance to round-off along a
periodic axis (tests/validation/test_gas_momentum.py).

Scatters (voidage, spread). On the CPU (chunks > 0) the beads are cut into SCATTER_CHUNKS_CPU
chunks of consecutive memory indices (coupling/layout.py); each chunk is one iteration (padded:
CHUNK_PAD) that adds its beads, in memory order, into its own copy of the node set with plain adds, and the copies are then
summed per node in chunk order (float atomics cost about eight times as much on a CPU: 56 atomic
adds a bead in the voidage and the spreading). The sums are a fixed order of the same products,
so eps, beta and bv do not depend on the thread count (they follow the memory order, as the
intruder's contact sum does). On a GPU (chunks = 0) each bead adds with float atomics, whose last
bits depend on the scheduling. Both forms add the same products, so they agree to round-off
(tests/validation/test_exchange.py).
Per-bead fields here are indexed by DEM memory index and are not permuted by DEM.reorder
(f_ext is): reorder only outside the span couple ... drag_frozen, and recompute (couple)
before reading u_p, beta_p, f_drag, f_press after a reorder.
"""
import math

import taichi as ti

from ..physics.layout import allocate, on_cpu
from .drag_laws import drag_coefficient
from .layout import SCATTER_CHUNKS_CPU, exchange_fields

CELLS = -1  # node-set id of the cell centres; 0, 1, 2: the x-, y-, z-face grids
# Taichi 1.7's CPU range loop gives each thread one contiguous block of at least 512 iterations
# (its make_cpu_multithreaded_range_for pass), so a loop over 16 chunks would run on one thread:
# the chunk loops run CHUNK_PAD iterations a chunk, one of which adds the chunk's beads
CHUNK_PAD = 512


@ti.data_oriented
class Exchange:
    """Voidage and drag coupling between a DEM bead set and a MAC Grid.

    dem: a DEM built with ext_force=True (reads x, v, radius, n; writes f_ext).
    grid: the Grid (reads u, v, w, p, eps; writes eps, beta_x/y/z, bv_x/y/z).
    rho_g (kg/m^3), mu_g (Pa s): gas properties; eps_min: lower clamp of eps.
    chunks: the scatters' bead chunks (module docstring, Scatters; None: SCATTER_CHUNKS_CPU on
    the CPU, 0, float atomics, on a GPU).
    Every field is allocated here, once; the kernels compile once per instance.
    """

    def __init__(self, dem, grid, rho_g: float, mu_g: float, eps_min: float = 0.3, chunks: int | None = None):
        if not getattr(dem, "has_ext", False):
            raise ValueError("Exchange needs a DEM built with ext_force=True (it writes f_ext)")
        if not 0.0 < eps_min < 1.0:
            raise ValueError(f"eps_min = {eps_min} must lie in (0, 1)")
        self.dem, self.grid = dem, grid
        self.shape = tuple(grid.shape)
        self.periodic = tuple(getattr(grid, "periodic", ()))
        self.h = tuple(grid.h)
        self.inv_h = tuple(1.0 / hh for hh in self.h)
        self.cell_volume = float(grid.cell_volume)
        # node sets: index 0 = cells, 1..3 = faces normal to x, y, z
        self._off = [(0.5, 0.5, 0.5)]
        self._nodes = [self.shape]
        for axis in range(3):
            off = [0.5, 0.5, 0.5]
            off[axis] = 0.0
            m = list(self.shape)
            m[axis] += 1
            self._off.append(tuple(off))
            self._nodes.append(tuple(m))
        if chunks is None:
            chunks = SCATTER_CHUNKS_CPU if on_cpu() else 0
        self.chunks = int(chunks)  # 0: float atomics (module docstring, Scatters)
        allocate(self, exchange_fields(dem.capacity, self.shape, self.chunks))

        self.set_gas(rho_g, mu_g, eps_min)

    def set_gas(self, rho_g: float, mu_g: float, eps_min: float = None):
        """Change the gas properties (run-time values: no recompilation)."""
        if rho_g <= 0.0 or mu_g <= 0.0:
            raise ValueError(f"rho_g = {rho_g} and mu_g = {mu_g} must be positive")
        self.rho_g[None] = float(rho_g)
        self.mu_g[None] = float(mu_g)
        if eps_min is not None:
            self.eps_min[None] = float(eps_min)

    # ------------------------------------------------------------ stencil helpers
    @ti.func
    def _stencil(self, x, nodes: ti.template()):
        """Base and upper node indices (folded into the node set) and fractions t for bead at x."""
        s = x * ti.Vector(ti.static(self.inv_h)) - ti.Vector(ti.static(self._off[nodes + 1]))
        fl = ti.floor(s)
        t = s - fl
        i = ti.cast(fl, ti.i32)
        top = ti.Vector(ti.static(self._nodes[nodes + 1])) - 1
        low = ti.Vector([0, 0, 0])
        if ti.static(nodes >= 0 and self.shape[nodes] >= 2 and nodes not in self.periodic):
            # a face grid along its normal: the interior faces only (module docstring)
            top[nodes] -= 1
            low[nodes] = 1
        i0 = ti.max(ti.min(i, top), low)
        i1 = ti.max(ti.min(i + 1, top), low)
        for a in ti.static(self.periodic):
            n = ti.static(self.shape[a])
            i0[a] = (i[a] % n + n) % n
            i1[a] = (i0[a] + 1) % n
        return i0, i1, t

    @ti.func
    def _gather(self, fld: ti.template(), x, nodes: ti.template()):
        """sum_f fld_f W_f(x) on node set `nodes`."""
        i0, i1, t = self._stencil(x, nodes)
        idx = [i0, i1]
        wt = [1.0 - t, t]
        acc = 0.0
        for a, b, c in ti.static(ti.ndrange(2, 2, 2)):
            acc += wt[a][0] * wt[b][1] * wt[c][2] * fld[idx[a][0], idx[b][1], idx[c][2]]
        return acc

    @ti.func
    def _scatter(self, fld: ti.template(), x, nodes: ti.template(), q):
        """fld_f += q W_f(x) on node set `nodes` (float atomics)."""
        i0, i1, t = self._stencil(x, nodes)
        idx = [i0, i1]
        wt = [1.0 - t, t]
        for a, b, c in ti.static(ti.ndrange(2, 2, 2)):
            fld[idx[a][0], idx[b][1], idx[c][2]] += ti.cast(wt[a][0] * wt[b][1] * wt[c][2] * q, fld.dtype)

    @ti.func
    def _scatter_part(self, part: ti.template(), k, x, nodes: ti.template(), q):
        """part[k, f] += q W_f(x): chunk k's own copy of a node set (one thread per chunk, so
        plain adds; the same products as _scatter)."""
        i0, i1, t = self._stencil(x, nodes)
        idx = [i0, i1]
        wt = [1.0 - t, t]
        for a, b, c in ti.static(ti.ndrange(2, 2, 2)):
            i, j, m = idx[a][0], idx[b][1], idx[c][2]
            part[k, i, j, m] = part[k, i, j, m] + ti.cast(wt[a][0] * wt[b][1] * wt[c][2] * q, part.dtype)

    @ti.func
    def _sum_parts(self, fld: ti.template(), part: ti.template()):
        """fld_f = sum_k part[k, f], k = 0, 1, ... in order; the copies cleared for the next
        scatter."""
        for I in ti.grouped(fld):
            acc = ti.cast(0.0, part.dtype)
            for k in range(ti.static(self.chunks)):
                acc += part[k, I[0], I[1], I[2]]
                part[k, I[0], I[1], I[2]] = ti.cast(0.0, part.dtype)
            fld[I] = ti.cast(acc, fld.dtype)

    @ti.func
    def _chunk(self, v, n):
        """Iteration v of a chunk loop (chunks * CHUNK_PAD iterations): its chunk k and beads
        [a0, a1), consecutive memory indices (the DEM's cell order); the chunk's beads for the
        first of its CHUNK_PAD iterations, none for the others."""
        k = v // ti.static(CHUNK_PAD)
        a0 = (k * n) // ti.static(self.chunks)
        a1 = ((k + 1) * n) // ti.static(self.chunks)
        if v % ti.static(CHUNK_PAD) != 0:
            a1 = a0
        return k, a0, a1

    @ti.func
    def _face_gradp(self, i, j, k, axis: ti.template()):
        """dp/dx_axis on face (i, j, k) of the faces normal to axis; boundary faces copy the
        first interior face; 0 when the grid has one cell along axis."""
        g = 0.0
        n = ti.static(self.shape[axis])
        if ti.static(axis in self.periodic):
            I = ti.Vector([i, j, k])
            J = I
            J[axis] = (I[axis] + n - 1) % n
            g = (self.grid.p[I] - self.grid.p[J]) * ti.static(self.inv_h[axis])
        elif ti.static(n > 1):
            I = ti.Vector([i, j, k])
            I[axis] = ti.max(ti.min(I[axis], n - 1), 1)
            J = I - ti.Vector.unit(3, axis, ti.i32)
            g = (self.grid.p[I] - self.grid.p[J]) * ti.static(self.inv_h[axis])
        return g

    @ti.func
    def _gradp_cells(self):
        """gradp_c = ((grad p)_lo(c) + (grad p)_hi(c))/2 per axis: each cell's mean of its two face
        gradients (module docstring, Pressure), once per launch for every bead's gather."""
        for I in ti.grouped(self.gradp_c):
            g = ti.Vector([0.0, 0.0, 0.0])
            for axis in ti.static(range(3)):
                J = I  # the cell's upper face along axis (face i + 1 of the faces normal to axis)
                J[axis] += 1
                if ti.static(axis in self.periodic):
                    J[axis] %= ti.static(self.shape[axis])  # face n is face 0
                g[axis] = 0.5 * (self._face_gradp(I[0], I[1], I[2], axis) + self._face_gradp(J[0], J[1], J[2], axis))
            self.gradp_c[I] = g

    @ti.func
    def _gather_gradp(self, x):
        """(grad p)_a = sum_c W_c(a) gradp_c: the cells' mean face gradients weighted by the bead's
        cell weights (those of the voidage), so that the beads' pressure forces are the
        complement of the gas's (module docstring). _gradp_cells must have run in this launch."""
        i0, i1, t = self._stencil(x, CELLS)
        idx = [i0, i1]
        wt = [1.0 - t, t]
        acc = ti.Vector([0.0, 0.0, 0.0])
        for a, b, c in ti.static(ti.ndrange(2, 2, 2)):
            acc += wt[a][0] * wt[b][1] * wt[c][2] * self.gradp_c[idx[a][0], idx[b][1], idx[c][2]]
        return acc

    # ------------------------------------------------------------ per-bead and per-grid pieces
    # (funcs, so that the fused kernels below run the same arithmetic as the single ones)
    @ti.func
    def _solid_of_bead(self, a):
        r = self.dem.radius[a]
        return (4.0 / 3.0 * math.pi) * r * r * r / ti.static(self.cell_volume)

    @ti.func
    def _voidage_body(self):
        n = self.dem.n[None]
        if ti.static(self.chunks):
            for v in range(ti.static(self.chunks * CHUNK_PAD)):
                k, a0, a1 = self._chunk(v, n)
                for a in range(a0, a1):
                    self._scatter_part(self.part_solid, k, self.dem.x[a], CELLS, self._solid_of_bead(a))
            self._sum_parts(self.solid, self.part_solid)
        else:
            for I in ti.grouped(self.solid):
                self.solid[I] = 0.0
            for a in range(n):
                self._scatter(self.solid, self.dem.x[a], CELLS, self._solid_of_bead(a))
        self.n_clamped[None] = 0
        for I in ti.grouped(self.solid):
            e = 1.0 - self.solid[I]
            if e < self.eps_min[None]:
                e = self.eps_min[None]
                self.n_clamped[None] += 1
            self.grid.eps[I] = ti.min(e, 1.0)

    @ti.func
    def _interpolate_bead(self, a):
        x = self.dem.x[a]
        self.u_p[a] = ti.cast(ti.Vector([self._gather(self.grid.u, x, 0),
                                         self._gather(self.grid.v, x, 1),
                                         self._gather(self.grid.w, x, 2)]), self.u_p.dtype)
        self.eps_p[a] = ti.cast(self._gather(self.grid.eps, x, CELLS), self.eps_p.dtype)
        self.gradp_p[a] = ti.cast(self._gather_gradp(x), self.gradp_p.dtype)

    @ti.func
    def _set_forces(self, a, r, fd):
        """f_drag = fd, f_press = F_p = -V_a (grad p)_a, f_ext = their sum, for bead a of radius r."""
        fp = -(4.0 / 3.0 * math.pi) * r * r * r * self.gradp_p[a]
        self.f_drag[a] = ti.cast(fd, self.f_drag.dtype)
        self.f_press[a] = ti.cast(fp, self.f_press.dtype)
        self.dem.f_ext[a] = ti.cast(fd + fp, self.dem.f_ext.dtype)

    @ti.func
    def _drag_bead(self, a, rho, mu):
        r = self.dem.radius[a]
        slip = ti.cast(self.u_p[a], float) - self.dem.v[a]  # (in f64 under mixed)
        beta = drag_coefficient(r, rho, mu, self.eps_p[a], slip.norm())
        self.beta_p[a] = ti.cast(beta, self.beta_p.dtype)
        self._set_forces(a, r, beta * slip)

    @ti.func
    def _drag_frozen_bead(self, a):
        self._set_forces(a, self.dem.radius[a], self.beta_p[a] * (ti.cast(self.u_p[a], float) - self.dem.v[a]))

    @ti.func
    def _zero_faces(self):
        for I in ti.grouped(self.grid.beta_x):
            self.grid.beta_x[I] = ti.cast(0.0, self.grid.beta_x.dtype)
            self.grid.bv_x[I] = ti.cast(0.0, self.grid.bv_x.dtype)
        for I in ti.grouped(self.grid.beta_y):
            self.grid.beta_y[I] = ti.cast(0.0, self.grid.beta_y.dtype)
            self.grid.bv_y[I] = ti.cast(0.0, self.grid.bv_y.dtype)
        for I in ti.grouped(self.grid.beta_z):
            self.grid.beta_z[I] = ti.cast(0.0, self.grid.beta_z.dtype)
            self.grid.bv_z[I] = ti.cast(0.0, self.grid.bv_z.dtype)

    @ti.func
    def _spread_bead(self, a):
        x = self.dem.x[a]
        b = self.beta_p[a] * ti.static(1.0 / self.cell_volume)
        v = self.dem.v[a]
        self._scatter(self.grid.beta_x, x, 0, b)
        self._scatter(self.grid.bv_x, x, 0, b * v[0])
        self._scatter(self.grid.beta_y, x, 1, b)
        self._scatter(self.grid.bv_y, x, 1, b * v[1])
        self._scatter(self.grid.beta_z, x, 2, b)
        self._scatter(self.grid.bv_z, x, 2, b * v[2])

    @ti.func
    def _spread_bead_part(self, k, a):
        """_spread_bead into chunk k's copies."""
        x = self.dem.x[a]
        b = self.beta_p[a] * ti.static(1.0 / self.cell_volume)
        v = self.dem.v[a]
        self._scatter_part(self.part_beta_x, k, x, 0, b)
        self._scatter_part(self.part_bv_x, k, x, 0, b * v[0])
        self._scatter_part(self.part_beta_y, k, x, 1, b)
        self._scatter_part(self.part_bv_y, k, x, 1, b * v[1])
        self._scatter_part(self.part_beta_z, k, x, 2, b)
        self._scatter_part(self.part_bv_z, k, x, 2, b * v[2])

    @ti.func
    def _sum_face_parts(self):
        self._sum_parts(self.grid.beta_x, self.part_beta_x)
        self._sum_parts(self.grid.bv_x, self.part_bv_x)
        self._sum_parts(self.grid.beta_y, self.part_beta_y)
        self._sum_parts(self.grid.bv_y, self.part_bv_y)
        self._sum_parts(self.grid.beta_z, self.part_beta_z)
        self._sum_parts(self.grid.bv_z, self.part_bv_z)

    @ti.func
    def _periodic_faces(self):
        for a in ti.static(self.periodic):  # face n of a periodic axis is face 0
            be = ti.static((self.grid.beta_x, self.grid.beta_y)[a])
            bv = ti.static((self.grid.bv_x, self.grid.bv_y)[a])
            n = ti.static(self.shape[a])
            for I in ti.grouped(be):
                if I[a] == n:
                    J = I
                    J[a] = 0
                    be[I] = be[J]
                    bv[I] = bv[J]

    # ------------------------------------------------------------ kernels
    @ti.kernel
    def voidage(self):
        """Gas volume fraction from the bead volumes (CIC on the cell centres, mirror-folded).

        solid_c = sum_a V_a W_c(a) / V_c;  eps_c = min(1, max(eps_min, 1 - solid_c)).
        Reads dem.x, dem.radius, dem.n, eps_min; writes solid, n_clamped (cells with
        1 - solid_c < eps_min), grid.eps. See also roll_voidage.
        """
        self._voidage_body()

    @ti.kernel
    def roll_voidage(self):
        """eps_old <- eps, then voidage() (a flow step's first step, in one launch).
        Reads grid.eps and what voidage() reads; writes grid.eps_old and what it writes."""
        for I in ti.grouped(self.grid.eps):
            self.grid.eps_old[I] = self.grid.eps[I]
        self._voidage_body()

    @ti.kernel
    def interpolate(self):
        """Gas velocity, eps and pressure gradient at each bead (CIC on each node set).

        u_a = sum_f (u, v, w)_f W_f(a) on the x-, y-, z-face grids; eps_a = sum_c eps_c W_c(a);
        (grad p)_a = sum_c W_c(a) [(grad p)_lo(c) + (grad p)_hi(c)]/2 per component, the face
        gradients from cell pressures (module docstring, Pressure).
        Reads dem.x, dem.n, grid.u, grid.v, grid.w, grid.eps, grid.p; writes gradp_c, u_p, eps_p,
        gradp_p.
        """
        self._gradp_cells()
        for a in range(self.dem.n[None]):
            self._interpolate_bead(a)

    @ti.kernel
    def drag(self):
        """Bead forces from the interpolated gas state (Eqs. 8-9 and F_p = -V_a grad p).

        beta_a = 6 pi mu_g R_a F(Re_a, eps_a), Re_a = 2 R_a rho_g eps_a |u_a - v_a| / mu_g,
        F_d = beta_a (u_a - v_a), F_p = -V_a (grad p)_a, f_ext = F_d + F_p.
        Reads u_p, eps_p, gradp_p, dem.v, dem.radius, dem.n, rho_g, mu_g;
        writes beta_p, f_drag, f_press, dem.f_ext.
        """
        rho, mu = self.rho_g[None], self.mu_g[None]
        for a in range(self.dem.n[None]):
            self._drag_bead(a, rho, mu)

    @ti.kernel
    def drag_frozen(self):
        """Bead forces with the stored beta_a (after the gas step: momentum-exact against the
        semi-implicit source bv - beta u^{n+1}): F_d = beta_a (u_a - v_a), F_p = -V_a (grad p)_a.
        Reads beta_p, u_p, gradp_p, dem.v, dem.radius, dem.n; writes f_drag, f_press, dem.f_ext.
        """
        for a in range(self.dem.n[None]):
            self._drag_frozen_bead(a)

    @ti.kernel
    def spread(self):
        """Drag coefficients back to the faces, same weights as :meth:`interpolate` (overwrites).

        beta_f = sum_a beta_a W_f(a) / V_c,  bv_f = sum_a beta_a v_a,c W_f(a) / V_c, per face grid
        (module docstring, Scatters). Reads beta_p, dem.x, dem.v, dem.n; writes grid.beta_x/y/z,
        grid.bv_x/y/z (and the chunks' copies).
        """
        n = self.dem.n[None]
        if ti.static(self.chunks):
            for v in range(ti.static(self.chunks * CHUNK_PAD)):
                k, a0, a1 = self._chunk(v, n)
                for a in range(a0, a1):
                    self._spread_bead_part(k, a)
            self._sum_face_parts()
        else:
            self._zero_faces()
            for a in range(n):
                self._spread_bead(a)
        self._periodic_faces()

    @ti.kernel
    def couple(self):
        """interpolate, drag and spread in one launch and one sweep of the beads: bead forces
        and the gas drag source from one state (the same arithmetic as the three kernels).
        Reads and writes what the three read and write."""
        self._gradp_cells()
        rho, mu = self.rho_g[None], self.mu_g[None]
        n = self.dem.n[None]
        if ti.static(self.chunks):
            for v in range(ti.static(self.chunks * CHUNK_PAD)):
                k, a0, a1 = self._chunk(v, n)
                for a in range(a0, a1):
                    self._interpolate_bead(a)
                    self._drag_bead(a, rho, mu)
                    self._spread_bead_part(k, a)
            self._sum_face_parts()
        else:
            self._zero_faces()
            for a in range(n):
                self._interpolate_bead(a)
                self._drag_bead(a, rho, mu)
                self._spread_bead(a)
        self._periodic_faces()

    @ti.kernel
    def gas_forces(self):
        """interpolate and drag_frozen in one launch (after the gas step: the beads' forces with
        the stored beta_a). Reads and writes what the two read and write."""
        self._gradp_cells()
        for a in range(self.dem.n[None]):
            self._interpolate_bead(a)
            self._drag_frozen_bead(a)

    # ------------------------------------------------------------ host side
    def clamped(self) -> int:
        """Number of cells clamped at eps_min by the last :meth:`voidage`."""
        return int(self.n_clamped[None])

    def momentum_totals(self) -> dict:
        """Host-side check (not for the step loop): total drag on the beads, sum_a F_d,a, and
        the total gas source, sum_f s_p,f V_c = sum_f (bv_f - beta_f u_f) V_c (should be its
        negative), in N, as numpy 3-vectors."""
        import numpy as np
        n = self.dem.n[None]
        bead = self.f_drag.to_numpy()[:n].sum(axis=0)
        g = self.grid
        gas = []
        for c, (be, bv, u) in enumerate(((g.beta_x, g.bv_x, g.u), (g.beta_y, g.bv_y, g.v),
                                         (g.beta_z, g.bv_z, g.w))):
            s = bv.to_numpy() - be.to_numpy() * u.to_numpy()
            if c in self.periodic:  # face n is face 0: count it once
                s = np.take(s, range(self.shape[c]), axis=c)
            gas.append(s.sum() * self.cell_volume)
        gas = np.array(gas)
        return {"bead_drag": bead, "gas_source": gas}
