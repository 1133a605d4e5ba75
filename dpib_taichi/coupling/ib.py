"""Immersed boundary for the intruder: Lagrangian markers, the regularised delta function and
direct forcing after Uhlmann (2005), with multi-direct forcing (Luo et al. 2007; Breugem 2012).

Xu et al. (2013), Eq. 10: s_ibm = sum_m F_m delta(r - r_m), with F_m such that the gas velocity
at the sphere surface equals the rigid-body velocity there. Symbols: D the intruder diameter,
R = D/2, X_c its centre, V its velocity, Omega its angular velocity; h the grid spacing (for a
non-cubic cell, h = (hx hy hz)^(1/3) in the marker count and volume, and the kernel is applied
per axis in units of that axis's spacing); V_c = hx hy hz the cell volume; rho the gas density.

Markers
-------
N_L markers on the sphere of radius R_m = R - r_d h (r_d: the retraction, a fraction of a cell,
Breugem 2012; 0 by default), spread by the golden-spiral (Fibonacci) lattice
z_l = 1 - (2l + 1)/N_L, phi_l = l pi (3 - sqrt 5), l = 0 .. N_L - 1, which gives nearly equal
areas per marker (measured: nearest-neighbour distances 0.86-0.98 h at D/h = 5, 8, 16).

Their number and volume come from a shell one cell thick around the marker sphere::

    V_shell(d) = (4 pi/3) [(d/2 + h/2)^3 - (d/2 - h/2)^3] = (4 pi/3) (3 (d/2)^2 h + h^3/4)
               = (pi h/3) (3 d^2 + h^2)
    N_L  = ceil(V_shell(D) / h^3) = ceil((pi/3) (3 (D/h)^2 + 1))         (80 at D/h = 5)
    dV_l = V_shell(D_m) / N_L,   D_m = D - 2 r_d h                        (0.995 h^3 at D/h = 5)

so each marker carries about one cell of volume and the markers are about h apart
(Uhlmann 2005: the forcing is then of the right strength without marker-overlap corrections).
A sphere's markers need no orientation: X_l = X_c + r_l with the lattice r_l fixed.

Delta function (Roma, Peskin & Berger 1999, three-point kernel)
---------------------------------------------------------------
::

    phi(r) = (1 + sqrt(1 - 3 r^2)) / 3                 |r| <= 1/2
           = (5 - 3|r| - sqrt(1 - 3 (1 - |r|)^2)) / 6   1/2 <= |r| <= 3/2
           = 0                                          otherwise
    delta_h(x) = phi(x/hx) phi(y/hy) phi(z/hz) / V_c

On any unit lattice, sum_j phi(s - j) = 1 and sum_j (s - j) phi(s - j) = 0 for every s (and
sum_j phi(s - j)^2 = 1/2), so interpolation reproduces constant and linear fields exactly.
Each velocity component lives on its own face grid (MAC): nodes at x_d = (i + o_d) h_d with
o_d = 0 along the face normal and 1/2 along the other two axes. For a marker at X, per axis,
s = X_d/h_d - o_d, i_n = floor(s + 1/2) (the nearest node) and the three nodes i_n - 1, i_n,
i_n + 1 carry the weights phi(s - i) (every other node is 1.5 or more away: weight 0). The
tensor product W_fl = prod_d phi(s_d - i_d) gives::

    interpolation   u_l = sum_f u_f W_fl            (= sum_f u_f delta_h(x_f - X_l) V_c)
    spreading       f_f = sum_l F_l W_fl dV_l / V_c (= sum_l F_l delta_h(x_f - X_l) dV_l)

Box boundary (fold): a node index outside [0, m - 1] (m nodes along that axis of that face
grid) is folded onto the nearest boundary node, whose weight is added there (the rule of the
bead exchange, coupling/exchange.py). So sum_f W_fl = 1 for every marker anywhere, and
momentum is conserved exactly: sum_f f_f V_c = sum_l F_l dV_l. Near a wall the first moment is
lost (the fold is a mirror of the kernel), which is harmless: there the wall sets the gas
velocity anyway. Along a face grid's normal the boundary nodes are the wall (or inflow) faces,
whose velocity the predictor fixes: the force spread onto them is taken by the wall.

Direct forcing and its scale
----------------------------
The predictor of physics/fluid/flow.py solves, on each face f whose velocity is not fixed by a
boundary condition, a_f u*_f = r_f + f_ib,f with a_f = eps_old,f rho/dt + beta_f (kg/(m^3 s)) and
r_f everything else. f_ib therefore moves u*_f by f_ib,f / a_f. Direct forcing (one pass):

    1. u* = predict(f_ib = 0); u_l = sum_f u*_f W_fl (per component)
    2. F_l = a_l (U_l - u_l), U_l = V + Omega x (X_l - X_c),  a_l = sum_f a_f W_fl   (N/m^3)
    3. f_ib = spread(F_l); u* = predict(f_ib); project.

F_l is a force per volume: a_l is the kernel average of the predictor's own diagonal, which is
rho/dt for a bead-free gas (eps = 1, beta = 0): F_l = rho (U_l - u_l)/dt, Uhlmann's force per
mass times rho (the issue's "f_ib = rho eps_f (U_l - u_l)/dt spread", with the implicit bead
drag added to the gain where beads touch the intruder). After step 3 the velocity at marker l
changes by

    delta u_l = sum_f W_fl (1/a_f) sum_m a_m (U_m - u_m) W_fm dV_m / V_c
              ~= sum_m M_lm (U_m - u_m),     M_lm = sum_f W_fl W_fm dV_m / V_c

(a_f smooth over the 3-cell stencil), so the slip is removed to first order: M is O(1) with
markers about h apart and dV ~ h^3, but it is not the identity (overlapping kernels), so a
residual (I - M)(U - u) of the same order remains. Multi-direct forcing removes it: n_md
passes of 2-3, each F_l += a_l (U_l - u_l^(s)) with u^(s) from the last re-predicted u*
(f_ib the spread of the accumulated F_l). Its fixed point u_l = U_l does not depend on the
gain; the gain only sets the convergence rate, so including beta_f makes it converge as fast
inside a bed as in free gas. The re-predict is exactly the predictor with f_ib (the flow solver
owns the boundary faces); it reuses the first pass's momentum fluxes (FlowSolver.predict_again:
u^n, eps and eps_old do not change within the step), so each forcing pass costs the predictor's
last kernel only.

The projection then changes u* by -C_f G p', so the no-slip condition holds to O(dt) after the
step (Uhlmann 2005), not exactly.

Force and torque of the gas on the intruder
-------------------------------------------
The gas inside the sphere (eps = 1 there: no beads inside the intruder) obeys
rho d/dt int_Vp u dV = (surface traction from the outside gas) + rho g V_p + (IB force on it).
Taking the whole IB force sum_l F_l dV_l as acting on the gas (Uhlmann 2005, Eq. 18; Kempe and
Froehlich 2012 for the internal term), the force of the gas on the intruder is

    F_fluid = -sum_l F_l dV_l + rho d/dt(int_Vp u dV) - rho V_p g
    T_fluid = -sum_l (X_l - X_c) x F_l dV_l + rho d/dt(int_Vp r x u dV),   r = x - X_c

The -rho V_p g term is the buoyancy, because the gas pressure here contains the hydrostatic part
(it vanishes with g = 0); V_p = pi D^3/6 exactly. The internal-fluid integrals, two treatments
(the constructor's ``internal``):

* ``"grid"`` (default; Kempe and Froehlich 2012, Breugem 2012): from the gas on the grid,
  per component c and face f of that component's face grid,

      P_c = int_Vp u_c dV ~= sum_f alpha_f u_f V_c
      L = int_Vp r x u dV ~= sum_c sum_f alpha_f r_f x (u_f e_c) V_c,   r_f = x_f - X_c

  with alpha_f the fraction of the face's control volume (the box hx x hy x hz about x_f) inside
  the sphere, evaluated as the mean over SUB^3 = 64 sub-points of that box of the ramp
  clamp((R_a - |x - X_c|)/w + 1/2, 0, 1), w = h/2, and R_a from R_a^3 + R_a w^2/4 = R^3 (the
  ramp's continuum volume is then exactly (4 pi/3) R^3). alpha_f is continuous in X_c (no jumps
  as the sphere crosses the grid). Faces farther than R_a + w/2 + half the box diagonal have
  alpha_f = 0, nearer than R_a - w/2 - the half diagonal alpha_f = 1; the sum runs over a
  support box of the face grid about X_c (its faces outside the box grid skipped), serially
  (deterministic, no atomics; 0.3 ms a step at D/h = 5). Accuracy (measured on a unit lattice,
  random centres and paths): sum_f alpha_f V_c = V_p within 1.6e-4 at D/h = 5 and 5e-5 at D/h = 8
  on every face grid, and its change as the sphere moves, |d(sum alpha V_c)/dX| h/V_p, at most
  4.4e-3 at D/h = 5. (The single-point ramp clamp((R - |x_f - X_c|)/h + 1/2, 0, 1) is 4% too large
  at D/h = 5, and with the radius corrected it still varies by 3.6% with the position, which puts
  a spurious force rho V d(sum alpha V_c)/dt of up to half the net weight on the E4 sphere of
  ten Cate et al. 2002, by that estimate.) For a rigid rotation, L = (2/5) V_p R^2 Omega + 8% at D/h = 5 (3% at D/h = 8):
  face-centre values with cut-cell fractions overweight the surface. d/dt is the backward
  difference between two calls of :meth:`step` (one flow step), each integral taken with the
  sphere where it is at that step (the Lagrangian derivative of the moving volume's momentum);
  the last integrals are u_int_prev, l_int_prev. With no history (a fresh start) the previous
  integral is taken from the gas before the step.
* ``"rigid"``: the rigid-body approximation int_Vp u dV = V_p V, int_Vp r x u dV = (2/5) V_p R^2
  Omega (the gas inside moves with the sphere): rho V_p dV/dt and rho (2/5) V_p R^2 dOmega/dt,
  the backward differences of the body's velocity between two calls of :meth:`step`.

Both are explicit (lagged by one flow step: the body is advanced with the F_fluid of the last
flow step). Evidence for the default (ten Cate E2 oil, D/h = 5, the sphere's density varied;
scenes/validation/ten_cate_E2.toml): at rho_I/rho = 1.16 the two give the same peak settling
velocity (0.05954 and 0.05953 m/s), "rigid" after an oscillation over the first 0.3 s (the
step-to-step change of the acceleration has a standard deviation of 0.28 m/s^2, "grid" 0.04),
while "grid" carries a small noise on the plateau (6.8e-3 m/s^2, 0.5% of the net weight per
mass: the lattice variation of sum alpha_f V_c above); at 1.04 "rigid" oscillates from one flow
step to the next (its acceleration changes sign 47 times in the first 0.6 s, "grid" not once);
at 0.52 (a rising sphere) "rigid" blows up within 0.1 s (NaN pressure) and "grid" rises
smoothly to the lid. After one impulsive step from rest the gas inside moves at only about 0.4
of the sphere's speed (tests/unit/test_ib_kernel.py), which "rigid" takes as 1. For a solid in a gas
(rho_I/rho ~ 2000) the term is negligible either way. The history a resumed run needs is
:meth:`checkpoint`.

:meth:`reset_history` (a fresh start) also sets F_fluid = -rho V_p g, the force on a body at rest
in gas at rest, which the body then feels over the first flow step (instead of no gas force:
a sphere in oil would fall freely for a step). The force and torque are written to the body's
f_fluid, t_fluid fields and returned; the reaction -sum F_l dV_l alone is kept in
:attr:`IBCoupler.force_ib`. The gas density and gravity are the flow solver's, read at every
step.

Order within a flow step (the Model drives it; see physics/fluid/flow.py)
------------------------------------------------------------------------
DEM substeps (beads and intruder advance to t + dt, F_fluid held) -> eps, beta, bv of the beads
-> :meth:`IBCoupler.step` (predict, n_md forcing passes with re-predict, project; markers at
the intruder's new position and velocity) -> bead drag from u^{n+1} (exchange.drag_frozen).

Validated settings (tests/validation/test_ib_sphere_drag.py): at D/h = 5 use n_md = 3 and
r_d = 0.5 (RECOMMENDED): a fixed sphere's steady C_D is then within 6% of Schiller-Naumann at
Re = 1, 10, 50 in an 8 D box; r_d = 0.3 (Breugem's value for D/h = 12-16) gives +17% at Re = 10.
The constructor defaults (n_md = 1, r_d = 0) are Uhlmann's original scheme.

Determinism: the spreading runs over the markers in order on one thread on the CPU (plain adds;
a few hundred markers) and with float atomic adds on a GPU (last bits depend on the thread
order); the force and torque sums are serial loops over the markers and the
internal integrals serial loops over the support box (deterministic). Nothing leaves the device
in a step except what :meth:`step` returns (six numbers, only with ``sync=True``).
"""
import math

import numpy as np
import taichi as ti

from ..physics.fluid.flow import _face_eps
from ..physics.layout import allocate, on_cpu
from .layout import ib_fields


RECOMMENDED = {"n_md": 3, "retraction": 0.5}  # validated at D/h = 5 (module docstring)
INTERNAL = ("grid", "rigid")  # treatments of the internal-fluid term (module docstring)
DEFAULT_INTERNAL = "grid"
SUB = 4  # sub-points per axis in a face's control volume (internal fraction alpha_f)


# ----------------------------------------------------------------------------- markers

def marker_count(diameter: float, h: float) -> int:
    """N_L = ceil((pi/3) (3 (D/h)^2 + 1)): the one-cell shell volume over h^3."""
    q = float(diameter) / float(h)
    return int(math.ceil(math.pi / 3.0 * (3.0 * q * q + 1.0) - 1e-9))


def shell_volume(diameter: float, h: float) -> float:
    """(4 pi/3) [(d/2 + h/2)^3 - (d/2 - h/2)^3] = (pi h/3) (3 d^2 + h^2), m^3."""
    return math.pi * h / 3.0 * (3.0 * diameter * diameter + h * h)


def marker_volume(diameter: float, h: float, retraction: float = 0.0) -> float:
    """dV_l = V_shell(D - 2 r_d h) / N_L(D), m^3 (about h^3)."""
    return shell_volume(diameter - 2.0 * retraction * h, h) / marker_count(diameter, h)


def sphere_markers(n: int, radius: float) -> np.ndarray:
    """(n, 3) golden-spiral points on the sphere of the given radius about the origin."""
    k = np.arange(n, dtype=float)
    z = 1.0 - (2.0 * k + 1.0) / n
    rho = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = k * math.pi * (3.0 - math.sqrt(5.0))
    return radius * np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=1)


# ----------------------------------------------------------------------------- internal fraction

def alpha_radius(radius: float, width: float) -> float:
    """R_a with R_a^3 + R_a w^2/4 = R^3: the radius at which the linear ramp of width w,
    clamp((R_a - r)/w + 1/2, 0, 1), has the sphere's volume (4 pi/3) R^3 (Newton, to round-off)."""
    r = float(radius)
    for _ in range(60):
        r -= (r ** 3 + r * width * width / 4.0 - radius ** 3) / (3.0 * r * r + width * width / 4.0)
    return r


def internal_fraction_np(rel, h, radius: float) -> np.ndarray:
    """Numpy twin of the device alpha_f: rel (..., 3) face positions minus the sphere centre (m),
    h = (hx, hy, hz) (m); the mean over SUB^3 sub-points of the face's control volume of the ramp
    clamp((R_a - |x|)/w + 1/2, 0, 1), w = (hx hy hz)^(1/3)/2, R_a = alpha_radius(R, w)."""
    rel = np.asarray(rel, dtype=float)
    h = np.asarray(h, dtype=float)
    w = 0.5 * float(np.prod(h)) ** (1.0 / 3.0)
    ra = alpha_radius(radius, w)
    sub = (np.arange(SUB) + 0.5) / SUB - 0.5
    acc = np.zeros(rel.shape[:-1])
    for a in sub:
        for b in sub:
            for e in sub:
                p = rel + np.array([a, b, e]) * h
                acc += np.clip((ra - np.linalg.norm(p, axis=-1)) / w + 0.5, 0.0, 1.0)
    return acc / SUB ** 3


# ----------------------------------------------------------------------------- delta kernel

def roma_phi_np(r):
    """The Roma-Peskin-Berger three-point kernel phi(r) (r in cells), numpy twin of roma_phi."""
    a = np.abs(np.asarray(r, dtype=float))
    inner = (1.0 + np.sqrt(np.maximum(0.0, 1.0 - 3.0 * a * a))) / 3.0
    outer = (5.0 - 3.0 * a - np.sqrt(np.maximum(0.0, 1.0 - 3.0 * (1.0 - a) ** 2))) / 6.0
    return np.where(a <= 0.5, inner, np.where(a <= 1.5, outer, 0.0))


@ti.func
def roma_phi(r):
    """phi(r), r in cells (module docstring)."""
    a = ti.abs(r)
    v = 0.0
    if a <= 0.5:
        v = (1.0 + ti.sqrt(ti.max(0.0, 1.0 - 3.0 * a * a))) / 3.0
    elif a <= 1.5:
        v = (5.0 - 3.0 * a - ti.sqrt(ti.max(0.0, 1.0 - 3.0 * (1.0 - a) * (1.0 - a)))) / 6.0
    return v


# ----------------------------------------------------------------------------- the coupler

@ti.data_oriented
class IBCoupler:
    """Direct-forcing immersed boundary between an Intruder and the gas (module docstring).

    grid: a Grid built with ib=True (f_ib_x/y/z are written here); flow: the FlowSolver on it;
    body: the Intruder (reads x, v, w; writes f_fluid, t_fluid); rho_f: gas density,
    kg/m^3 (None: flow.rho; must equal it); n_md: forcing passes per step (>= 1; 1 is
    Uhlmann's single direct forcing); retraction r_d: markers on the sphere of radius
    D/2 - r_d h (0 <= r_d < D/(2h)); internal: "grid" (Kempe and Froehlich 2012: the
    internal-fluid term from the grid velocities inside the sphere) or "rigid" (the rigid-body
    approximation; module docstring); integrate_by_column: the support box's integrals a
    thread per column of faces (None: on a GPU; serial on the CPU). The gas density and gravity
    are read from the flow solver at every step (a cached coupler follows a scene's new rho, g).
    Fields (allocated once): r_l (marker offsets X_l - X_c, m), u_l (interpolated gas velocity,
    m/s), F_l (marker force densities, N/m^3), and 0-d sums force_ib, torque_ib (the reaction
    -sum F_l dV_l, N, and its torque, N m), v_prev, w_prev (body velocity at the last step;
    "rigid"), u_int, l_int (int_Vp u dV, m^4/s, and int_Vp r x u dV, m^5/s, from the grid at
    this step) and u_int_prev, l_int_prev (the same at the last step; "grid"). The history to
    checkpoint is :meth:`checkpoint` (restore with :meth:`restore`).
    """

    def __init__(self, grid, flow, body, rho_f=None, n_md: int = 1, retraction: float = 0.0,
                 internal: str = DEFAULT_INTERNAL, integrate_by_column=None):
        if not getattr(grid, "has_ib", False):
            raise ValueError("IBCoupler needs a Grid built with ib=True (it writes f_ib_*)")
        if flow.grid is not grid:
            raise ValueError("IBCoupler: flow solver and grid do not belong together")
        rho_f = flow.rho if rho_f is None else float(rho_f)
        if abs(rho_f - flow.rho) > 1e-12 * flow.rho:
            raise ValueError(f"rho_f = {rho_f} differs from the flow solver's rho = {flow.rho}")
        if int(n_md) < 1:
            raise ValueError(f"n_md = {n_md}: need at least one forcing pass")
        if internal not in INTERNAL:
            raise ValueError(f"internal = {internal!r}: one of {', '.join(map(repr, INTERNAL))}")
        self.grid, self.flow, self.body = grid, flow, body
        self.n_md = int(n_md)
        self.internal = internal
        self.h = tuple(grid.h)
        self.inv_h = tuple(1.0 / x for x in self.h)
        self.cell_volume = float(grid.cell_volume)
        self.h_eff = self.cell_volume ** (1.0 / 3.0)
        D = body.diameter
        if not 0.0 <= retraction < 0.5 * D / self.h_eff:
            raise ValueError(f"retraction = {retraction}: need 0 <= r_d < D/(2h) = "
                             f"{0.5 * D / self.h_eff:.3g}")
        self.retraction = float(retraction)
        self.n_markers = marker_count(D, self.h_eff)
        self.marker_radius = 0.5 * D - self.retraction * self.h_eff
        self.dV = marker_volume(D, self.h_eff, self.retraction)
        self.offsets = sphere_markers(self.n_markers, self.marker_radius)
        # node counts of the three face grids
        self._nodes = tuple(tuple(s) for s in grid.face_shapes)
        # internal fraction alpha_f (module docstring): ramp width, volume-exact radius, the
        # distances inside/outside which alpha_f = 1/0 without sub-sampling, the support box
        self.alpha_width = 0.5 * self.h_eff
        self.alpha_radius = alpha_radius(0.5 * D, self.alpha_width)
        half_diag = 0.5 * math.sqrt(sum(x * x for x in self.h))
        self._r_in = self.alpha_radius - 0.5 * self.alpha_width - half_diag
        self._r_out = self.alpha_radius + 0.5 * self.alpha_width + half_diag
        reach = [self.alpha_radius + 0.5 * self.alpha_width + 0.5 * x for x in self.h]
        self._reach = tuple(reach)
        self._box = tuple(int(math.floor(2.0 * reach[d] / self.h[d])) + 2 for d in range(3))
        # the support box's integrals (_integrate): serial on the CPU; on a GPU a thread per
        # column of faces (box_x x box_y columns of box_z faces, per component), the column
        # sums then added in a fixed order
        cpu = on_cpu()
        self.integrate_by_column = not cpu if integrate_by_column is None else bool(integrate_by_column)
        columns = self._box[0] * self._box[1] if self.integrate_by_column else 0
        self.serial_spread = cpu  # _spread: one thread with plain adds on the CPU, atomics on a GPU
        allocate(self, ib_fields(self.n_markers, columns))
        self.r_l.from_numpy(self.offsets)
        self._rigid_primed = False  # v_prev, w_prev hold the last step's body velocity
        self._grid_primed = False   # u_int_prev, l_int_prev hold the last step's integrals

    @property
    def rho_f(self) -> float:
        """Gas density, kg/m^3 (the flow solver's, read at every step)."""
        return self.flow.rho

    @property
    def gravity(self) -> tuple:
        return tuple(self.flow.gravity)

    @property
    def _primed(self) -> bool:
        """Whether the last step's history is held (the Model's checkpoint writes this flag;
        setting it True re-primes the grid integrals from the gas at the next step unless
        :meth:`restore` has set them)."""
        return self._rigid_primed

    @_primed.setter
    def _primed(self, value):
        self._rigid_primed = bool(value)
        self._grid_primed = False

    # ------------------------------------------------------------ stencil
    @ti.func
    def _stencil(self, X, c: ti.template()):
        """Node indices (folded) and weights of the marker at X on the face grid normal to c:
        idx[d, k], w[d, k] for axis d and the nodes k = 0, 1, 2 (i_n - 1, i_n, i_n + 1)."""
        idx = ti.Matrix.zero(ti.i32, 3, 3)
        w = ti.Matrix.zero(float, 3, 3)
        for d in ti.static(range(3)):
            o = ti.static(0.0 if d == c else 0.5)
            top = ti.static(self._nodes[c][d] - 1)
            s = X[d] * ti.static(self.inv_h[d]) - o
            n0 = ti.cast(ti.floor(s + 0.5), ti.i32)
            for k in ti.static(range(3)):
                i = n0 + k - 1
                w[d, k] = roma_phi(s - ti.cast(i, float))
                idx[d, k] = ti.max(0, ti.min(i, top))
        return idx, w

    @ti.func
    def _gather(self, fld: ti.template(), X, c: ti.template()):
        """sum_f fld_f W_f(X) on the face grid normal to c."""
        idx, w = self._stencil(X, c)
        acc = 0.0
        for a, b, e in ti.ndrange(3, 3, 3):
            acc += w[0, a] * w[1, b] * w[2, e] * fld[idx[0, a], idx[1, b], idx[2, e]]
        return acc

    @ti.func
    def _gather_gain(self, beta: ti.template(), X, c: ti.template(), rho, dt):
        """sum_f a_f W_f(X), a_f = eps_old,f rho/dt + beta_f (the predictor's diagonal)."""
        idx, w = self._stencil(X, c)
        acc = 0.0
        for a, b, e in ti.ndrange(3, 3, 3):
            I = ti.Vector([idx[0, a], idx[1, b], idx[2, e]])
            af = _face_eps(self.grid.eps_old, c, I, ti.Vector([0, 0, 0, 0, 0, 0])) * rho / dt + beta[I]  # no periodic axes with an intruder
            acc += w[0, a] * w[1, b] * w[2, e] * af
        return acc

    @ti.func
    def _scatter(self, fld: ti.template(), X, c: ti.template(), q):
        """fld_f += q W_f(X) on the face grid normal to c (float atomics; plain adds when the
        spreading runs on one thread, serial_spread)."""
        idx, w = self._stencil(X, c)
        for a, b, e in ti.ndrange(3, 3, 3):
            i, j, k = idx[0, a], idx[1, b], idx[2, e]
            if ti.static(self.serial_spread):
                fld[i, j, k] = fld[i, j, k] + ti.cast(w[0, a] * w[1, b] * w[2, e] * q, fld.dtype)
            else:
                fld[i, j, k] += ti.cast(w[0, a] * w[1, b] * w[2, e] * q, fld.dtype)

    # ------------------------------------------------------------ kernels
    @ti.kernel
    def _clear(self):
        """Reads nothing; writes F_l = 0 and grid.f_ib_x/y/z = 0."""
        for l in self.F_l:
            self.F_l[l] = ti.Vector([0.0, 0.0, 0.0])
        for I in ti.grouped(self.grid.f_ib_x):
            self.grid.f_ib_x[I] = ti.cast(0.0, self.grid.f_ib_x.dtype)
        for I in ti.grouped(self.grid.f_ib_y):
            self.grid.f_ib_y[I] = ti.cast(0.0, self.grid.f_ib_y.dtype)
        for I in ti.grouped(self.grid.f_ib_z):
            self.grid.f_ib_z[I] = ti.cast(0.0, self.grid.f_ib_z.dtype)

    @ti.kernel
    def _interpolate(self, u: ti.template(), v: ti.template(), w: ti.template()):
        """u_l = sum_f (u, v, w)_f W_fl per component. Reads body.x, r_l, u, v, w; writes u_l."""
        for l in self.r_l:
            X = self.body.x[None] + self.r_l[l]
            self.u_l[l] = ti.Vector([self._gather(u, X, 0), self._gather(v, X, 1),
                                     self._gather(w, X, 2)])

    @ti.kernel
    def _force(self, rho: float, dt: float):
        """One forcing pass: u_l from u*, F_l += a_l (U_l - u_l), U_l = V + Omega x r_l.
        Reads body.x, body.v, body.w, r_l, grid.u_star/v_star/w_star, grid.eps_old,
        grid.beta_x/y/z; writes u_l, updates F_l."""
        g = self.grid
        V = self.body.v[None]
        Om = self.body.w[None]
        for l in self.r_l:
            r = self.r_l[l]
            X = self.body.x[None] + r
            U = V + Om.cross(r)
            ul = ti.Vector([self._gather(g.u_star, X, 0), self._gather(g.v_star, X, 1),
                            self._gather(g.w_star, X, 2)])
            a = ti.Vector([self._gather_gain(g.beta_x, X, 0, rho, dt),
                           self._gather_gain(g.beta_y, X, 1, rho, dt),
                           self._gather_gain(g.beta_z, X, 2, rho, dt)])
            self.u_l[l] = ul
            self.F_l[l] += a * (U - ul)

    @ti.kernel
    def _spread(self):
        """f_ib = sum_l F_l W_fl dV_l / V_c on each face grid (overwrites; the markers in order
        on one thread on the CPU). Reads body.x, r_l, F_l; writes grid.f_ib_x/y/z."""
        g = self.grid
        for I in ti.grouped(g.f_ib_x):
            g.f_ib_x[I] = ti.cast(0.0, g.f_ib_x.dtype)
        for I in ti.grouped(g.f_ib_y):
            g.f_ib_y[I] = ti.cast(0.0, g.f_ib_y.dtype)
        for I in ti.grouped(g.f_ib_z):
            g.f_ib_z[I] = ti.cast(0.0, g.f_ib_z.dtype)
        ti.loop_config(serialize=ti.static(self.serial_spread))  # the markers in order on the CPU
        for l in range(ti.static(self.n_markers)):  # (a range loop: a struct loop ignores serialize)
            X = self.body.x[None] + self.r_l[l]
            q = self.F_l[l] * ti.static(self.dV / self.cell_volume)
            self._scatter(g.f_ib_x, X, 0, q[0])
            self._scatter(g.f_ib_y, X, 1, q[1])
            self._scatter(g.f_ib_z, X, 2, q[2])

    @ti.func
    def _alpha(self, rel):
        """alpha_f of the face at rel = x_f - X_c (module docstring): 1 or 0 away from the
        surface, else the mean of the ramp over SUB^3 sub-points of the face's control volume."""
        d = rel.norm()
        a = 0.0
        if d <= ti.static(self._r_in):
            a = 1.0
        elif d < ti.static(self._r_out):
            acc = 0.0
            for i, j, k in ti.ndrange(SUB, SUB, SUB):
                q = rel + ti.Vector([((i + 0.5) / SUB - 0.5) * ti.static(self.h[0]),
                                     ((j + 0.5) / SUB - 0.5) * ti.static(self.h[1]),
                                     ((k + 0.5) / SUB - 0.5) * ti.static(self.h[2])])
                acc += ti.min(1.0, ti.max(0.0, (ti.static(self.alpha_radius) - q.norm())
                                          * ti.static(1.0 / self.alpha_width) + 0.5))
            a = acc * ti.static(1.0 / SUB ** 3)
        return a

    @ti.func
    def _integrand(self, q: ti.template(), c: ti.template(), unit: ti.template(), I, X):
        """(alpha_f, alpha_f q_f V_c, (x_f - X_c) x its e_c) for face I of component c, zeros
        for a face outside the face grid (q = 1 with unit); the caller adds the two sums only
        where alpha_f > 0."""
        ok = True
        for d in ti.static(range(3)):
            if I[d] < 0 or I[d] > ti.static(self._nodes[c][d] - 1):
                ok = False
        al = 0.0
        val = 0.0
        lv = ti.Vector([0.0, 0.0, 0.0])
        if ok:
            rel = ti.Vector([0.0, 0.0, 0.0])
            for d in ti.static(range(3)):
                o = ti.static(0.0 if d == c else 0.5)
                rel[d] = (ti.cast(I[d], float) + o) * ti.static(self.h[d]) - X[d]
            al = self._alpha(rel)
            if al > 0.0:
                qf = 1.0
                if ti.static(not unit):
                    qf = q[I]
                val = al * qf * ti.static(self.cell_volume)
                lv = rel.cross(ti.Vector.unit(3, c, float) * val)
        return al, val, lv

    @ti.func
    def _box_origin(self, c: ti.template(), X):
        """The first face (index) of component c's support box about X."""
        i0 = ti.Vector([0, 0, 0])
        for d in ti.static(range(3)):
            o = ti.static(0.0 if d == c else 0.5)
            i0[d] = ti.cast(ti.floor((X[d] - ti.static(self._reach[d])) * ti.static(self.inv_h[d]) - o), ti.i32)
        return i0

    @ti.kernel
    def _integrate(self, u: ti.template(), v: ti.template(), w: ti.template(),
                   unit: ti.template(), P: ti.template(), L: ti.template()):
        """P = sum_f alpha_f q_f V_c e_c (int_Vp u dV) and L = sum_f alpha_f (x_f - X_c) x
        q_f e_c V_c (int_Vp r x u dV) over the faces of the support box about X_c (faces
        outside the box grid are skipped), q the face component of (u, v, w), or 1 with
        unit=True (then P holds sum_f alpha_f V_c per component). In a fixed order: serially
        face by face, or (integrate_by_column) a thread per column of faces, the columns then
        in order. Reads body.x, u, v, w; writes P, L (0-d vector fields) (and _col_p, _col_l)."""
        X = self.body.x[None]
        Ps = ti.Vector([0.0, 0.0, 0.0])
        Ls = ti.Vector([0.0, 0.0, 0.0])
        nb0, nb1, nb2 = ti.static(self._box[0], self._box[1], self._box[2])
        if ti.static(not self.integrate_by_column):
            for c in ti.static(range(3)):
                q = ti.static((u, v, w)[c])
                i0 = self._box_origin(c, X)
                ti.loop_config(serialize=True)
                for a, b, e in ti.ndrange(nb0, nb1, nb2):
                    al, val, lv = self._integrand(q, c, unit, i0 + ti.Vector([a, b, e]), X)
                    if al > 0.0:
                        Ps[c] += val
                        Ls += lv
        else:
            for c in ti.static(range(3)):
                q = ti.static((u, v, w)[c])
                for col in range(nb0 * nb1):
                    i0 = self._box_origin(c, X)
                    sp = 0.0
                    sl = ti.Vector([0.0, 0.0, 0.0])
                    for e in range(nb2):
                        al, val, lv = self._integrand(q, c, unit, i0 + ti.Vector([col // nb1, col % nb1, e]), X)
                        if al > 0.0:
                            sp += val
                            sl += lv
                    self._col_p[c, col] = sp
                    self._col_l[c, col] = sl
            for _ in range(1):  # serial, in a fixed order
                for c in ti.static(range(3)):
                    for col in range(nb0 * nb1):
                        Ps[c] += self._col_p[c, col]
                        Ls += self._col_l[c, col]
        P[None] = Ps
        L[None] = Ls

    @ti.kernel
    def _finish(self, rho: float, dt: float, primed: ti.i32, gx: float, gy: float, gz: float,
                m_f: float, i_f: float, grid_internal: ti.template()):
        """Force and torque on the body (module docstring), serial sums over the markers.
        m_f = V_p (m^3), i_f = (2/5) V_p R^2 (m^5). Reads F_l, r_l, body.v, body.w, v_prev,
        w_prev, u_int, l_int, u_int_prev, l_int_prev; writes force_ib, torque_ib, body.f_fluid,
        body.t_fluid, v_prev, w_prev, u_int_prev, l_int_prev."""
        fs = ti.Vector([0.0, 0.0, 0.0])
        ts = ti.Vector([0.0, 0.0, 0.0])
        ti.loop_config(serialize=True)
        for l in range(ti.static(self.n_markers)):
            f = self.F_l[l] * ti.static(self.dV)
            fs += f
            ts += self.r_l[l].cross(f)
        V = self.body.v[None]
        Om = self.body.w[None]
        dp = ti.Vector([0.0, 0.0, 0.0])  # d/dt int_Vp u dV
        dl = ti.Vector([0.0, 0.0, 0.0])  # d/dt int_Vp r x u dV
        if ti.static(grid_internal):
            dp = (self.u_int[None] - self.u_int_prev[None]) / dt
            dl = (self.l_int[None] - self.l_int_prev[None]) / dt
        elif primed:
            dp = m_f * (V - self.v_prev[None]) / dt
            dl = i_f * (Om - self.w_prev[None]) / dt
        g = ti.Vector([gx, gy, gz])
        self.force_ib[None] = -fs
        self.torque_ib[None] = -ts
        self.body.f_fluid[None] = -fs + rho * (dp - m_f * g)
        self.body.t_fluid[None] = -ts + rho * dl
        self.v_prev[None] = V
        self.w_prev[None] = Om
        self.u_int_prev[None] = self.u_int[None]
        self.l_int_prev[None] = self.l_int[None]

    # ------------------------------------------------------------ the step
    def step(self, dt: float, t: float = 0.0, sync: bool = True):
        """One flow step with the intruder: predict, n_md passes of (force, spread, predict),
        project. Writes grid.u.., p, f_ib_*, body.f_fluid, body.t_fluid.
        Returns (F_fluid, T_fluid) as numpy 3-vectors (N, N m) when sync, else None (the values
        stay on the device in body.f_fluid, body.t_fluid); the pressure solve's
        (iterations, residual) is kept in :attr:`last_solve`."""
        dt = float(dt)
        rho = self.flow.rho
        grid_internal = self.internal == "grid"
        g = self.grid
        if grid_internal and not self._grid_primed:
            # no history: int_Vp u^n dV from the gas before the step (at the body's position)
            self._integrate(g.u, g.v, g.w, False, self.u_int_prev, self.l_int_prev)
        self._clear()
        self.flow.predict(dt, t)
        for _ in range(self.n_md):
            self._force(rho, dt)
            self._spread()
            self.flow.predict_again(dt, t)  # (u^n's fluxes unchanged: only f_ib is new)
        self.last_solve = self.flow.project(dt, t)
        if grid_internal:
            self._integrate(g.u, g.v, g.w, False, self.u_int, self.l_int)
        b = self.body
        self._finish(rho, dt, int(self._rigid_primed), *self.flow.gravity, b.volume,
                     0.4 * b.volume * b.radius ** 2, grid_internal)
        self._rigid_primed = True
        self._grid_primed = grid_internal
        if sync:
            return (np.array(self.body.f_fluid[None].to_numpy(), dtype=float),
                    np.array(self.body.t_fluid[None].to_numpy(), dtype=float))
        return None

    def reset_history(self):
        """A fresh start: forget the history, and set F_fluid to the buoyancy -rho V_p g and
        T_fluid to 0 (the force on a body at rest in gas at rest), which the body feels over the
        first flow step. The next step's internal-fluid term is then zero ("rigid") or taken
        from the gas before that step ("grid")."""
        self._rigid_primed = False
        self._grid_primed = False
        rho, b = self.flow.rho, self.body
        b.f_fluid[None] = [-rho * b.volume * x for x in self.flow.gravity]
        b.t_fluid[None] = [0.0, 0.0, 0.0]

    HISTORY = ("v_prev", "w_prev", "u_int_prev", "l_int_prev")

    def checkpoint(self) -> dict:
        """The history the next step reads, as numpy arrays: v_prev, w_prev (m/s, rad/s),
        u_int_prev (m^4/s), l_int_prev (m^5/s), and primed (int64: 0 no history, 1 v_prev and
        w_prev hold the last step's values, 2 the grid integrals too)."""
        out = {k: getattr(self, k).to_numpy() for k in self.HISTORY}
        out["primed"] = np.int64(int(self._rigid_primed) + int(self._grid_primed))
        return out

    def restore(self, st: dict):
        """Inverse of :meth:`checkpoint`."""
        for k in self.HISTORY:
            getattr(self, k).from_numpy(np.asarray(st[k], dtype=float))
        p = int(st["primed"])
        self._rigid_primed = p >= 1
        self._grid_primed = p >= 2

    # ------------------------------------------------------------ host helpers (tests, output)
    def marker_positions(self) -> np.ndarray:
        """(N_L, 3) marker positions X_c + r_l, m."""
        return np.asarray(self.body.x[None].to_numpy(), dtype=float) + self.offsets

    def interpolate(self, which: str = "u") -> np.ndarray:
        """Interpolate the face velocities (which = "u": grid.u, v, w; "star": u_star..) to the
        markers; returns u_l as (N_L, 3) numpy (also left in the field u_l)."""
        g = self.grid
        if which == "u":
            self._interpolate(g.u, g.v, g.w)
        elif which == "star":
            self._interpolate(g.u_star, g.v_star, g.w_star)
        else:
            raise ValueError(f"which = {which!r}: 'u' or 'star'")
        return self.u_l.to_numpy()

    def spread(self, forces) -> None:
        """Set F_l (N_L, 3) N/m^3 and spread them to grid.f_ib_x/y/z."""
        self.F_l.from_numpy(np.asarray(forces, dtype=float).reshape(self.n_markers, 3))
        self._spread()

    def internal_integral(self, which: str = "u"):
        """(int_Vp u dV, int_Vp r x u dV) from the grid (which = "u": grid.u, v, w; "star":
        u_star..; "ones": a unit field per component, i.e. sum_f alpha_f V_c per component in the
        first entry), numpy 3-vectors, m^4/s and m^5/s (m^3 for "ones"). Leaves u_int, l_int."""
        g = self.grid
        fields = {"u": (g.u, g.v, g.w), "star": (g.u_star, g.v_star, g.w_star),
                  "ones": (g.u, g.v, g.w)}
        if which not in fields:
            raise ValueError(f"which = {which!r}: 'u', 'star' or 'ones'")
        self._integrate(*fields[which], which == "ones", self.u_int, self.l_int)
        return self.u_int[None].to_numpy(), self.l_int[None].to_numpy()

    def max_slip(self) -> float:
        """max_l |U_l - u_l| with u_l interpolated from the current u, v, w (m/s; a sync)."""
        ul = self.interpolate("u")
        st = self.body.state()
        U = st["velocity"] + np.cross(st["angular_velocity"], self.offsets)
        return float(np.abs(U - ul).max())
