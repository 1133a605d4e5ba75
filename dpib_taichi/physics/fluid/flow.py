"""The gas flow step: volume-averaged momentum and continuity on the MAC grid (projection method).

Equations (Xu et al. 2013, Eqs. 5-6; constant gas density rho, incompressible gas)
-----------------------------------------------------------------------------------
::

    d(eps rho u)/dt + div(eps rho u u) = -eps grad p - div(eps tau) + eps rho g + s_p (+ s_ibm)
    d(eps)/dt + div(eps u) = 0

eps: gas volume fraction (-); rho: gas density (kg/m^3); u: interstitial gas velocity (m/s);
p: pressure (Pa, hydrostatic part included); tau: Newtonian viscous stress, mu the dynamic
viscosity (Pa s); g: gravity (m/s^2); s_p = bv - beta u (N/m^3), the drag of the beads on the gas,
semi-implicit in u (beta, bv per face: see grid.py); s_ibm = f_ib (N/m^3), the immersed-boundary
force density, present only when the grid was built with ``ib=True``.

The momentum equation is discretised in this conservative form, on the control volume of each
face: its time derivative and its flux divergence are differences that telescope over the grid,
so that the gas's total momentum changes only by the sources (pressure, gravity, drag, IB force)
and by what crosses the box faces. The exchange with the beads is exact (coupling/exchange.py),
so gas and beads together change by gravity and the walls only.

Viscous term: ``div(eps tau) ~ div(eps mu grad u)``, tau reduced to its part mu grad u, in flux
form on the control-volume faces (below). Dropped: the transpose mu (grad u)^T and the
-(2/3) mu (div u) I. For eps = 1 they give mu grad(div u) = 0 and 0 (incompressible gas), so
the kept part is all of div(tau) = mu lap(u) there; where eps varies, div u = -(d eps/dt +
u . grad eps)/eps is not zero and they add terms of order mu |u| |grad eps|/h, small against
the drag beta u of the beds (beta ~ 150 mu (1 - eps)^2/(eps d^2) with cells h of 3 or more bead
diameters d). Each is a divergence itself: dropping it costs consistency there, not
conservation. The kept part carries the wall shear (no-slip walls) and reduces to today's
channel-flow operator.

Discretisation (one flow step dt, time t -> t + dt)
---------------------------------------------------
Staggered (MAC) grid of grid.py: u on x-faces, v on y-faces, w on z-faces, eps and p at cell
centres. On a face, eps_f = mean of the two adjacent cells' eps (the adjacent cell's value on a
boundary face). Three voidages enter a step (the coupler rolls them; grid.py):

* ``grid.eps`` = eps^{n+1}, from the beads' new positions: the continuity equation the projection
  enforces ends there, and the sources (pressure, gravity) take it;
* ``grid.eps_old`` = eps^n, where that continuity equation starts;
* ``grid.eps_u``: the eps_old of the flow step that produced u^n, i.e. eps^{n-1}.

u^n satisfied, in the previous step, ``(eps^n - eps^{n-1})/dt + D(eps^n_f u^n) = r`` (r: that
solve's residual; D: the cell divergence, sum over the faces of +-(eps_f u)/h). Its face fluxes
``F_f = eps^n_f u^n_f`` (eps_old on the face times u^n, m/s) are the only mass fluxes known before
the predictor that satisfy a discrete continuity equation, so they advect the momentum, and the
time derivative takes the two voidages that equation joins::

    (eps^n_f rho u* - eps^{n-1}_f rho u^n)/dt                                 (time derivative)

The inertia thus lags the sources by one flow step (the continuity equation lags the beads by
one already, model.py). Telescoping over steps holds exactly: the coefficient of u^{n+1} is
eps^n_f in this step and again, as eps_u, in the next. The quantity conserved is
``P = rho V_c sum_f eps_u,f u_f`` over the faces with a momentum equation (:meth:`FlowSolver.momentum`).

Control volume (CV) of a c-face I: the halves of the two cells I - e_c and I beside it, volume
fraction eps_f. Half the sum of those two cells' continuity equations is the CV's own::

    (eps^n_f - eps^{n-1}_f)/dt + sum_d [M_d(I) - M_d(I - e_d)]/h_d = (r_{I-e_c} + r_I)/2

with the mass fluxes through the CV faces (the cells' shared c-face cancels between the halves)::

    d = c:   M_c(J) = (F_c[J] + F_c[J + e_c])/2       at the centre of cell J (between c-faces J, J + e_c)
    d != c:  M_d(J) = (F_d[J - e_c + e_d] + F_d[J + e_d])/2
             on the edge between c-faces J and J + e_d: the upper d-faces of the two cells beside J.

Momentum fluxes
---------------
Through the CV face of M_d, per component q (the c-velocity) and direction d (Pa)::

    Phi_d = rho M_d (q_- + q_+)/2 - eps_e (mu + rho nu_num,d) (q_+ - q_-)/h_d

q_-, q_+ the two c-faces the CV face separates (along d). The first term is the advective flux,
central; the second the viscous flux eps mu dq/dx_d plus the added numerical diffusion (below) as
a flux, eps_e the voidage on the CV face (the cell's for d = c; the mean of the four cells around
the edge for d != c; both from grid.eps) and nu_num,e the larger of the two faces' nu_num,d
(below, "Stability"). Each CV
face has one flux, computed once (:func:`_fluxes`, by one function of its wrapped index) and
read by both CVs it separates, so the fluxes of two neighbouring CVs cancel to the bit and
sum_f over the grid leaves the box faces only.

With a uniform u = U: (q_- + q_+)/2 = U and q_+ - q_- = 0 on every CV face, the flux divergence is
rho U sum_d [M_d(I) - M_d(I - e_d)]/h_d = -rho U (eps^n_f - eps^{n-1}_f)/dt (+ residual), and the
predictor gives eps^n_f u* = eps^{n-1}_f U + (eps^n_f - eps^{n-1}_f) U = eps^n_f U: a uniform flow
stays uniform wherever eps varies in space and time, to the solver's residual (exactly where eps is
steady: fixed beads). Advecting with u instead of eps u, or taking grid.eps and grid.eps_old in the
time derivative (their difference is not what D(F) balances), would not.

Two assumptions of that exactness, which the caller keeps (the model does):

* a constant flow step: the CV's continuity equation holds over the previous step's dt_prev,
  (eps^n_f - eps^{n-1}_f)/dt_prev + D(F) = r, while the time derivative divides by this step's dt;
  with dt != dt_prev a uniform flow through moving beads changes by -U (eps^n_f - eps^{n-1}_f)
  (1 - dt/dt_prev)/eps^n_f in the step. The momentum balance does not depend on it (the time
  derivative telescopes whatever dt is). model.py keeps dt_f = n_sub dt fixed; FlowSolver.predict
  warns once when dt differs from the previous flow step's while eps_u != eps_old (not checked
  after set_uniform, which starts a new history).
* the three voidages rolled together: code that writes grid.eps_old by hand (a new state, a
  restart) must write grid.eps_u as well, normally eps_u = eps_old (u then has no history; the
  correction sets eps_u <- eps_old after every step, set_uniform(eps=) and Model.set_state do
  the same); an eps_u left from another state makes the first step's time derivative, and
  FlowSolver.momentum, count u^n with that other voidage.

At the box faces:

* a wall across d != c: F_d = 0 there, and (q_- + q_+)/2 = 0 (no-slip ghost -q) or the diffusive
  flux is 0 (free-slip ghost q): no advective flux; the diffusive one is the wall's shear.
* a wall or inflow face normal to c (a fixed c-face): the first interior face's lower CV face is at
  the centre of the boundary cell, M = (F_b + F_1)/2 (F_b = 0 at a wall, U at the inflow plate):
  what crosses it enters the half cell beside the wall, which holds no unknown; it is the wall's
  impulse on the gas (its pressure on the wall), not a loss of the scheme
  (:meth:`FlowSolver.wall_force` sums the walls' share, with the pressure and the half cells).
* an open face normal to c (predicted): its CV reaches half a cell outside into a ghost cell with
  the inside cell's eps, q_ghost = q_b (zero gradient) and no diffusive flux; the ghost mass flux
  is extrapolated linearly, M = (3 F_b - F_in)/2, and across d != c the cells along c are clamped
  onto the inside one, which makes the CV's continuity equation the boundary cell's (so the free
  stream holds there too). What crosses the outer face leaves through the open face.
* periodic: the indices wrap (face n of a periodic axis is face 0).

1. Predictor, on every face whose normal velocity is not fixed by a boundary condition::

       (eps^n_f rho u* - eps_u,f rho u^n)/dt = -sum_d [Phi_d(I) - Phi_d(I - e_d)]/h_d
                                              - eps_f (G p^n)_f + eps_f rho g + bv_f - beta_f u* (+ f_ib)

   so ``u* = [eps_u,f rho u^n/dt - div(Phi) - eps_f G p^n + eps_f rho g + bv (+ f_ib)] /
   (eps_old,f rho/dt + beta_f)`` with the fluxes of u^n: the drag is implicit (backward Euler),
   stable and free of overshoot for any beta dt; advection and viscosity are explicit (forward
   Euler). (G p)_f = (p_hi - p_lo)/h; on an open face p = 0 half a cell away: (G p)_f = +-p_c/(h/2).

2. Pressure correction. The corrected velocity must satisfy the momentum balance with the
   new pressure p^{n+1} = p^n + p' (drag kept implicit)::

       (eps_old,f rho/dt + beta_f) (u^{n+1} - u*) = -eps_f (G p')_f
       =>  u^{n+1} = u* - C_f (G p')_f,    C_f = eps_f / (eps_old,f rho/dt + beta_f)

   and the discrete continuity equation ``(eps^{n+1} - eps^n)/dt + D(eps_f u^{n+1}) = 0``.
   Substituting::

       D(eps_f C_f G p') = D(eps_f u*) + (eps^{n+1} - eps^n)/dt

   i.e. ``div(A_f grad p') = b`` with ``A_f = eps_f^2 / (eps_old,f rho/dt + beta_f)`` (m^3 s/kg)
   and ``b = D(eps_f u*) + (eps^{n+1} - eps^n)/dt`` (1/s). This is exactly the form
   ``div(a grad p) = b`` that PressureSolver solves (a = A_f, b = b, its 7-point operator is
   D(A G .)), so the sign needs no flip. The correction uses the same A, D and G, hence after
   the correction ``D(eps_f u^{n+1}) + (eps^{n+1} - eps^n)/dt`` equals the solver's residual:
   |div| <= ||r||_2 <= tol ||b||_2 (``max_divergence`` measures it). The solve starts from
   p' = 0 every step.

3. p^{n+1} = p^n + p' on the cells; u^{n+1} = u* - C_f G p' on the predicted faces.

Stability: central fluxes plus the least numerical diffusion forward Euler needs
--------------------------------------------------------------------------------
The time integrator of the flux divergence is forward Euler: the fluxes are evaluated on u^n
only (the advected component and the mass fluxes alike); the IB re-predicts (coupling/ib.py)
evaluate the same fluxes again with f_ib added, and the projection (an orthogonal projection
for eps = 1) does not amplify. Frozen coefficients (eps steady and uniform, so eps_u = eps_old =
eps, and a uniform advecting velocity a, F = eps a), the flux divergence per direction is
eps rho [a_d (q_{+d} - q_{-d})/(2 h_d) - (nu + nu_num,d) (q_{+d} - 2 q + q_{-d})/h_d^2]: the
scheme is, there, central differences minus an added diffusion nu_num,d >= 0 (m^2/s) on top of
the viscous nu = mu/rho. A varying eps in time multiplies u^n by eps_u,f/eps_old,f, and the
mass fluxes then differ between the two CV faces along d, M_d,+- = M_d +- dM_d/2 with
sum_d dM_d/h_d = -(eps_old,f - eps_u,f)/dt (the CV's continuity). For a mode exp(i sum_d
theta_d x_d/h_d) this adds dt sum_d dM_d (1 - cos theta_d)/(2 h_d eps_old,f) to the frozen
factor: zero for the uniform mode (theta = 0, which continuity balances exactly, above), while
the grid-scale (checkerboard) mode theta_d = pi, which the central flux does not carry
(qbar = 0), keeps the factor 1 - (eps_old,f - eps_u,f)/eps_old,f = eps_u,f/eps_old,f per step.
That is not the frozen analysis's factor, but it is no instability:
the product over steps telescopes, prod_n eps^{n-1}_f/eps^n_f = eps_f(start)/eps_f(end) <=
1/eps_min, a bounded change of the mode's amplitude (its momentum eps_f q is what is kept),
whatever the number of steps. With the advecting
velocity a_d at a face (the component itself for d = c, else the mean of the four nearest
d-faces), a Fourier mode exp(i sum_d theta_d x_d/h_d) has the amplification factor::

    G = [1 - sum_d 4 D_d sin^2(theta_d/2) - i sum_d C_d sin(theta_d)] / (1 + beta_f dt/(eps_f rho))

with C_d = a_d dt/h_d, D_d = (nu + nu_num,d) dt/h_d^2, nu = mu/rho. The implicit drag only
divides (>= 1). Without it, |G| <= 1 for every theta iff (Hindmarsh, Gresho & Griffiths 1984,
Int. J. Numer. Meth. Fluids 4, 853: forward Euler, central advection-diffusion in n dims)::

    (i)  sum_d C_d^2 / D_d <= 2,        (ii)  sum_d D_d <= 1/2.

In 1-D (i) is the FTCS condition a^2 dt <= 2 (nu + nu_num). In 3-D it couples the
directions: per-direction a_d^2 dt <= 2 (nu + nu_num,d) allows sum = 6, unstable in a diagonal
flow (|G| = 1.18 at C_d = 0.3 in all three directions). We add the least diffusion that meets
(i): minimising sum_d nu_num,d/h_d^2 (the added part of sum_d D_d, which (ii) bounds) subject to
(i) and nu_num,d >= 0 is a convex problem whose optimality (KKT) conditions give::

    nu + nu_num,d = max(nu, kappa |a_d| h_d),
    kappa >= 0 the root of  sum_d a_d^2 dt / max(nu, kappa |a_d| h_d) = 2

and kappa = 0 where sum_d a_d^2 dt/nu <= 2 (central differences alone are stable; for an
isotropic nu that is |a|^2 dt <= 2 nu). :func:`_diffusion_scale` finds kappa by water filling
over the directions. In 1-D kappa = C/2 and nu_num = max(0, a^2 dt/2 - nu); for nu = 0,
kappa = C/2 in any dimension, C = sum_d |a_d| dt/h_d the local 3-D Courant number, and
kappa <= C/2 always. As a blend of the central and the first-order upwind flux (upwind adds
|a_d| h_d/2), the upwind weight is w_d = nu_num,d/(|a_d| h_d/2) = max(0, 2 kappa - 2/Pe_d),
Pe_d = |a_d| h_d/nu the cell Peclet number; w_d <= C, so it reaches the pure upwind scheme
(w_d = 1, the cap in the code) only past C = 1, where the CFL limit is broken anyway. In 1-D
with nu = 0 this is the Lax-Wendroff scheme (nu_num = a^2 dt/2). Condition (ii): sum_d D_d <=
nu dt sum_d 1/h_d^2 + kappa C <= x/2 + C^2/2, x = dt/dt_visc of :func:`flow_dt`, so it holds
when x + C^2 <= 1; the combined step of flow_dt has x + dt/dt_cfl = 1 and C <= sqrt(3) |a| dt/
h_min <= sqrt(3) cfl dt/dt_cfl < dt/dt_cfl for |a| <= u_max, cfl = 0.5 (the upwind scheme
needs the stricter x + C <= 1). This replaces a switch to upwind where the cell Peclet number
Pe_d > 2, which damped a moving body's boundary layer, where the fluid moves with the body,
whatever the step (cell Peclet 5 in ten Cate's E4: the added |a| h/2 was 2.7 times the oil's
nu, the peak settling speed 13.5% low at D/h = 5). The diagonal diffusion costs crosswind
smearing in a flow oblique to the grid (for a = (U, U, 0) and nu = 0 the net of nu_num and
forward Euler's -dt/2 a a is U^2 dt across the flow, none along it); a tensor diffusivity
(dt/2) a a (Dukowicz & Ramshaw 1979) would avoid that, with cross-derivative terms.
In flux form each face's nu_num,d comes from its own a (:func:`_diffusivity`), and the CV face
between faces f and f + e_d (the face itself beyond a box face) takes one value, as
conservation needs: nu_e = max(nu_num,d(f), nu_num,d(f + e_d)). Why the larger: face f's
diffusion is the difference of its two CV-face fluxes, [nu_+ (q_+ - q) - nu_- (q - q_-)]/h_d^2,
whose symbol for a mode theta_d is -(nu_+ + nu_-)(1 - cos theta_d)/h_d^2 + i (nu_+ - nu_-)
sin(theta_d)/h_d^2: frozen at f, the diffusivity the analysis above sees is the mean
(nu_+ + nu_-)/2 (the imaginary part is a drift (nu_+ - nu_-)/h_d added to a_d, of the size of
the change of nu_num over a cell). Condition (i) is met with equality by face f's own
nu_num,d (kappa is its root), and C_d^2/D_d falls as D_d grows, so face f is stable if, per d,
(nu_+ + nu_-)/2 >= nu_num,d(f). The mean of the faces, nu_+- = (nu_f + nu_f+-e_d)/2, gives
nu_f/2 + (nu_f-e_d + nu_f+e_d)/4, below nu_f wherever face f needs more than its neighbours (a
steep |a|: a boundary layer, the immersed boundary's shell), so (i) fails there; the larger of
the two gives nu_+- >= nu_f, so (i) holds at every face for its own a. Condition (ii) holds as
before: (nu_+ + nu_-)/2 is at most the largest nu_num,d of three neighbouring faces, each
within kappa |a_d| h_d <= (C/2) |a_d| h_d and the upwind cap |a_d| h_d/2 with |a_d| <= u_max,
which is all the bound via flow_dt uses. The cost is some more diffusion beside a peak of
nu_num than each face's own value would add (the non-conservative form).

Boundary conditions (per box face "x-", "x+", "y-", "y+", "z-", "z+")
---------------------------------------------------------------------
* wall (a face listed in ``walls``): normal velocity 0; tangential no-slip by ghost values
  q_ghost = -q_inside (q = 0 on the wall), or free-slip (``free_slip``) q_ghost = q_inside
  (zero shear). Pressure: zero normal gradient (Neumann for p').
* inflow (z- when ``inflow`` is given, whether or not "z-" is in walls: the distributor plate):
  eps_f w = U(t + dt) on every z- face (superficial velocity U in m/s, a number or a
  piecewise-linear ramp [[t0, U0], [t1, U1], ...], constant beyond the ends), tangential
  no-slip, Neumann for p'.
* open (a face not listed in ``walls``; by default only z+): the outflow at fixed pressure
  p = 0 on the face (Dirichlet for p', T_f = 2 A_f/h^2 in the solver), zero normal gradient
  for every velocity component (ghost = inside value); its normal face velocity is predicted
  and corrected like an interior one.
* periodic (both faces of an axis named in ``periodic``, x and/or y): the box wraps; face 0
  and face n normal to that axis are one face (``_periodic_face`` maps face n onto face 0, so
  both hold the same value), stencils reach across it (cell -1 is cell n - 1), and the
  pressure solver wraps likewise.
A closed box (every face a wall or periodic, no inflow) has an all-Neumann pressure problem;
PressureSolver projects its rhs onto mean zero, so the pressure is defined up to a constant.

Coupled order of operations within one flow step (the model drives it; this module owns 4-7)
-------------------------------------------------------------------------------------------
1. DEM: n_sub substeps of dt_p over dt_f with the drag and pressure force from the gas state
   (u^n, p^n) held fixed over the flow step.
2. grid.eps_old <- grid.eps (eps^n); grid.eps <- voidage from the beads' new positions
   (grid.eps_u still holds the eps_old of the previous step; 7. sets it to eps_old).
3. beta_*, bv_* on the faces from the beads at their new positions and velocities, with the
   slip velocity from u^n (the coupler).
4. FlowSolver.predict(dt): u* (drag implicit).
5. (intruder) IB forcing: interpolate u* to the markers, f_ib = (U_marker - u*)/dt spread to the
   faces, then predict(dt) again with f_ib included (multi-direct forcing: repeat 5).
6. FlowSolver.project(dt, t): boundary values at t + dt, A_f and b, pressure solve for p'.
7. u^{n+1} = u* - C_f G p', p^{n+1} = p^n + p', eps_u <- eps_old.
``step(dt, t)`` is 4, 6 and 7. The bead-side drag of the next flow step then uses u^{n+1}.

Time-step limits (:func:`flow_dt`)
----------------------------------
dt_cfl = cfl h_min / u_max (advection), dt_visc = rho / (2 mu sum_d 1/h_d^2) (3-D explicit
diffusion; rho h^2/(6 mu) for a uniform grid), combined dt = 1/(1/dt_cfl + 1/dt_visc) (the
bound under which forward-Euler upwind advection plus explicit diffusion is stable, and so the
blended advection above). The implicit drag needs no limit.

Implementation: module-level kernels take the fields as ``ti.template()`` and every number
(rho, mu, g, dt, boundary codes) as a run-time argument, so several FlowSolvers on one Grid share
their compiled predictor. Kernels list the fields they read and write (inputs first, outputs
last). Nothing leaves the device inside a step except the pressure solver's convergence checks.
"""
import math
import warnings

import numpy as np
import taichi as ti

from ...constants import FACES, GRAVITY
from ..layout import allocate
from .layout import flow_fields
from .pressure import PressureSolver

# boundary codes per box face
WALL, SLIP, OPEN, INFLOW, PERIODIC = 0, 1, 2, 3, 4
_BC = ti.types.vector(6, ti.i32)
# No float vector types at module level: ti.types.vector(3, float) would fix `float` to the
# precision in force at import time (f32 before ti.init), so spacings and gravity are passed
# as scalars (a scalar `float` annotation follows the default precision at compile time).


# ----------------------------------------------------------------------------- host helpers

def inflow_velocity(spec, t: float) -> float:
    """Superficial inflow velocity U(t), m/s: spec is a number (constant) or a piecewise-linear
    ramp [[t0, U0], [t1, U1], ...] with strictly increasing times, constant beyond the ends."""
    if spec is None:
        return 0.0
    if isinstance(spec, (int, float)):
        return float(spec)
    pts = np.asarray(spec, dtype=float).reshape(-1, 2)
    return float(np.interp(t, pts[:, 0], pts[:, 1]))


def flow_dt(grid, u_max: float, rho: float, mu: float, cfl: float = 0.5) -> dict:
    """Time-step limits of the explicit parts of the flow step (module docstring).

    Returns {"dt_cfl": cfl h_min/u_max (inf for u_max = 0), "dt_visc": rho/(2 mu sum 1/h_d^2)
    (= rho h^2/(6 mu) on a uniform grid; inf for mu = 0), "dt": 1/(1/dt_cfl + 1/dt_visc)}, s."""
    h = grid.h
    dt_cfl = cfl * min(h) / u_max if u_max > 0.0 else math.inf
    dt_visc = rho / (2.0 * mu * sum(1.0 / x ** 2 for x in h)) if mu > 0.0 else math.inf
    inv = sum(0.0 if math.isinf(x) else 1.0 / x for x in (dt_cfl, dt_visc))
    return {"dt_cfl": dt_cfl, "dt_visc": dt_visc, "dt": (1.0 / inv) if inv > 0.0 else math.inf}


# ----------------------------------------------------------------------------- device helpers

@ti.func
def _unit(d: ti.template()):
    return ti.Vector.unit(3, d, ti.i32)


@ti.func
def _periodic_face(bc, c: ti.template(), I, n):
    """Face I normal to c, with face n of a periodic axis mapped onto face 0 (the same face)."""
    J = I
    if bc[2 * c] == PERIODIC and I[c] == n:
        J[c] = 0
    return J


@ti.func
def _seam_cells(c: ti.template(), I, n):
    """The two cells across the periodic seam (face 0 = face n) normal to c: (cell n - 1, cell 0)."""
    lo = I
    hi = I
    lo[c] = n - 1
    hi[c] = 0
    return lo, hi


@ti.func
def _face_eps(eps: ti.template(), c: ti.template(), I, bc):
    """eps on face I of the faces normal to c: mean of the two cells, the one cell on the box
    (on a periodic axis the two cells across the seam)."""
    n = eps.shape[c]
    r = 0.0
    if bc[2 * c] == PERIODIC and (I[c] == 0 or I[c] == n):
        lo, hi = _seam_cells(c, I, n)
        r = 0.5 * (eps[hi] + eps[lo])
    elif I[c] == 0:
        r = eps[I]
    elif I[c] == n:
        r = eps[I - _unit(c)]
    else:
        r = 0.5 * (eps[I] + eps[I - _unit(c)])
    return r


@ti.func
def _q_at(q: ti.template(), c: ti.template(), bc, I):
    """Face component q (faces normal to c) at index I, which may lie one step beyond the box
    in one direction: across a face d != c, ghost = -inside (wall no-slip or inflow) or +inside
    (free-slip, open); along c (beyond an open face) zero gradient; across a periodic axis d
    the value one period (n_d cells) away."""
    J = I
    sgn = 1.0
    for d in ti.static(range(3)):
        nd = ti.static(q.shape[d] - int(d == c))  # cells along d
        if J[d] < 0:
            if bc[2 * d] == PERIODIC:
                J[d] += nd
            else:
                J[d] = 0
                if ti.static(d != c):
                    if bc[2 * d] == WALL or bc[2 * d] == INFLOW:
                        sgn = -1.0
        elif J[d] > q.shape[d] - 1:
            if bc[2 * d] == PERIODIC:
                J[d] -= nd
            else:
                J[d] = q.shape[d] - 1
                if ti.static(d != c):
                    if bc[2 * d + 1] == WALL or bc[2 * d + 1] == INFLOW:
                        sgn = -1.0
    return sgn * q[J]


@ti.func
def _adv_vel(u: ti.template(), v: ti.template(), w: ti.template(), c: ti.template(),
             d: ti.template(), I, bc):
    """Velocity component d at face I of the faces normal to c (d != c): mean of the four
    nearest d-faces (cells I - e_c and I, clamped to the box along c, or wrapped on a periodic
    axis; d-faces I_d, I_d + 1)."""
    f = ti.static((u, v, w)[d])
    n = f.shape[c]
    lo = I - _unit(c)
    hi = I
    if bc[2 * c] == PERIODIC:
        lo[c] = (lo[c] + n) % n
        hi[c] = hi[c] % n
    else:
        lo[c] = ti.max(lo[c], 0)
        hi[c] = ti.min(hi[c], n - 1)
    ed = _unit(d)
    return 0.25 * (f[lo] + f[hi] + f[lo + ed] + f[hi + ed])


@ti.func
def _grad_p(p: ti.template(), c: ti.template(), I, h, bc):
    """(G p)_f on face I normal to c: (p_hi - p_lo)/h inside and across a periodic seam; p = 0
    half a cell beyond on the other box faces (used on open faces only)."""
    n = p.shape[c]
    r = 0.0
    if bc[2 * c] == PERIODIC and (I[c] == 0 or I[c] == n):
        lo, hi = _seam_cells(c, I, n)
        r = (p[hi] - p[lo]) / h
    elif I[c] == 0:
        r = p[I] / (0.5 * h)
    elif I[c] == n:
        r = -p[I - _unit(c)] / (0.5 * h)
    else:
        r = (p[I] - p[I - _unit(c)]) / h
    return r


@ti.func
def _face_kind(bc, c: ti.template(), I, n):
    """-1 for an interior face (periodic seams included), else the boundary code of the box
    face it lies on."""
    kind = -1
    if bc[2 * c] == PERIODIC:
        kind = -1
    elif I[c] == 0:
        kind = bc[2 * c]
    elif I[c] == n:
        kind = bc[2 * c + 1]
    return kind


@ti.func
def _diffusion_scale(a, h, nu, dt):
    """kappa >= 0 (module docstring, "Advection"): the root of
    sum_d a_d^2 dt / max(nu, kappa |a_d| h_d) = 2, 0 where sum_d a_d^2 dt/nu <= 2 (central
    differences stable as they are), C/2 for nu = 0 (C = sum_d |a_d| dt/h_d). Water filling:
    start with every direction active (nu_d = kappa |a_d| h_d), solve for kappa, drop the
    directions where kappa |a_d| h_d <= nu (there nu_d = nu), repeat; kappa only falls, and
    after at most three solves the set is the optimum's."""
    kappa = 0.0
    if nu <= 0.0:
        for d in ti.static(range(3)):
            kappa += 0.5 * ti.abs(a[d]) * dt / h[d]
    else:
        s_c = 0.0
        for d in ti.static(range(3)):
            s_c += a[d] * a[d] * dt / nu
        if s_c > 2.0:
            act = ti.Vector([1, 1, 1])
            for _ in ti.static(range(4)):
                num = 0.0
                rest = 0.0
                for d in ti.static(range(3)):
                    if act[d] == 1:
                        num += ti.abs(a[d]) * dt / h[d]
                    else:
                        rest += a[d] * a[d] * dt / nu
                if rest < 2.0:  # always (a dropped direction has kappa |a_d| h_d <= nu)
                    kappa = num / (2.0 - rest)
                for d in ti.static(range(3)):
                    if kappa * ti.abs(a[d]) * h[d] <= nu:
                        act[d] = 0
    return kappa


@ti.func
def _wrap_cell(bc, a: ti.template(), J, n):
    """Cell index J with its component a brought into [0, n - 1]: wrapped on a periodic axis,
    clamped onto the boundary cell otherwise (the ghost cell beyond an open face or a wall)."""
    K = J
    if bc[2 * a] == PERIODIC:
        K[a] = (K[a] + n) % n
    else:
        K[a] = ti.min(ti.max(K[a], 0), n - 1)
    return K


@ti.func
def _mass_flux(eps_old: ti.template(), f: ti.template(), d: ti.template(), J, bc):
    """F_d = eps_old_f u_d on d-face J (m/s): the face flux of the continuity equation that u^n
    satisfied (its step's eps was this step's eps_old). J in range."""
    return _face_eps(eps_old, d, J, bc) * f[J]


@ti.func
def _flux_along(c: ti.template(), q: ti.template(), nu: ti.template(), u: ti.template(),
                v: ti.template(), w: ti.template(), eps: ti.template(), eps_old: ti.template(),
                J, bc, hc, rho, mu):
    """Momentum flux Phi_c (Pa) of the c-component through the control-volume face at the
    centre of cell J[c] (J[c] in [-1, n_c]: -1 and n_c are the ghost cells beyond an open face):
    rho M qbar - eps_c (mu + rho nu_num) (q_{J+1} - q_J)/h_c, M = (F_J + F_{J+1})/2 (module
    docstring, "Momentum fluxes")."""
    f = ti.static((u, v, w)[c])
    n = eps.shape[c]
    r = 0.0
    if bc[2 * c] == PERIODIC or (J[c] >= 0 and J[c] <= n - 1):
        lo = _wrap_cell(bc, c, J, n)
        hi = lo + _unit(c)  # <= face n, which on a periodic axis holds face 0's values
        m = 0.5 * (_mass_flux(eps_old, f, c, lo, bc) + _mass_flux(eps_old, f, c, hi, bc))
        qbar = 0.5 * (q[lo] + q[hi])
        nu_e = ti.max(nu[lo][c], nu[hi][c])  # the larger: each face's own (i) holds (docstring)
        r = rho * m * qbar - eps[lo] * (mu + rho * nu_e) * (q[hi] - q[lo]) / hc
    else:
        # beyond an open face: ghost q = q_b (zero gradient), no diffusive flux, and the mass
        # flux extrapolated linearly, M = (3 F_b - F_in)/2 (the ghost half-cell's continuity)
        b = J
        i = J
        if J[c] < 0:
            b[c] = 0
            i[c] = 1
        else:
            b[c] = n
            i[c] = n - 1
        m = 1.5 * _mass_flux(eps_old, f, c, b, bc) - 0.5 * _mass_flux(eps_old, f, c, i, bc)
        r = rho * m * q[b]
    return r


@ti.func
def _flux_across(c: ti.template(), d: ti.template(), q: ti.template(), nu: ti.template(),
                 u: ti.template(), v: ti.template(), w: ti.template(), eps: ti.template(),
                 eps_old: ti.template(), J, bc, hd, rho, mu):
    """Momentum flux Phi_d (Pa, d != c) of the c-component through the control-volume face on
    the edge between c-faces J and J + e_d (J[d] in [-1, n_d - 1]): rho M qbar - eps_e (mu +
    rho nu_num) (q_{J+e_d} - q_J)/h_d, M the mean of the upper d-face fluxes of the two cells
    beside face J (module docstring, "Momentum fluxes")."""
    f = ti.static((u, v, w)[d])
    nc = eps.shape[c]
    nd = eps.shape[d]
    K = J
    if bc[2 * d] == PERIODIC:
        K[d] = (K[d] + nd) % nd
    ed = _unit(d)
    # the two cells beside c-face K along c, on the wall cell beyond an open face
    lo = _wrap_cell(bc, c, K - _unit(c), nc)
    hi = _wrap_cell(bc, c, K, nc)
    m = 0.5 * (_mass_flux(eps_old, f, d, lo + ed, bc) + _mass_flux(eps_old, f, d, hi + ed, bc))
    q0 = _q_at(q, c, bc, K)
    q1 = _q_at(q, c, bc, K + ed)
    # eps on the edge: the four cells around it (clamped onto the box)
    e = 0.25 * (eps[_wrap_cell(bc, d, lo, nd)] + eps[_wrap_cell(bc, d, hi, nd)]
                + eps[_wrap_cell(bc, d, lo + ed, nd)] + eps[_wrap_cell(bc, d, hi + ed, nd)])
    # nu_num on the edge: the larger of the two c-faces sharing it (the face itself beyond a box
    # face), so that each face's own condition (i) holds (module docstring, "Stability")
    na = _wrap_cell(bc, d, K, nd)
    nb = _wrap_cell(bc, d, K + ed, nd)
    nu_e = ti.max(nu[na][d], nu[nb][d])
    return rho * m * 0.5 * (q0 + q1) - e * (mu + rho * nu_e) * (q1 - q0) / hd


@ti.func
def _diffusivity_component(c: ti.template(), q: ti.template(), u: ti.template(),
                           v: ti.template(), w: ti.template(), bc, h, nu_mol, dt,
                           nu: ti.template()):
    n = q.shape[c] - 1
    for K in ti.grouped(q):
        I = _periodic_face(bc, c, K, n)
        a = ti.Vector([0.0, 0.0, 0.0])
        for d in ti.static(range(3)):
            if ti.static(d == c):
                a[d] = q[I]
            else:
                a[d] = _adv_vel(u, v, w, c, d, I, bc)
        kappa = _diffusion_scale(a, h, nu_mol, dt)
        r = ti.Vector([0.0, 0.0, 0.0])
        for d in ti.static(range(3)):
            # nu_num = max(0, kappa |a_d| h_d - nu), at most the upwind scheme's |a_d| h_d/2
            up = 0.5 * ti.abs(a[d]) * h[d]
            r[d] = ti.min(up, ti.max(0.0, 2.0 * kappa * up - nu_mol))
        nu[K] = r


@ti.kernel
def _diffusivity(u: ti.template(), v: ti.template(), w: ti.template(), bc: _BC, hx: float,
                 hy: float, hz: float, nu_mol: float, dt: float, nu_x: ti.template(),
                 nu_y: ti.template(), nu_z: ti.template()):
    """The added diffusivity nu_num,d per face and direction (m^2/s; module docstring,
    "Advection"), from the advecting velocity of u^n at the face.
    Reads u, v, w; writes nu_x, nu_y, nu_z."""
    h = ti.Vector([hx, hy, hz])
    _diffusivity_component(0, u, u, v, w, bc, h, nu_mol, dt, nu_x)
    _diffusivity_component(1, v, u, v, w, bc, h, nu_mol, dt, nu_y)
    _diffusivity_component(2, w, u, v, w, bc, h, nu_mol, dt, nu_z)


@ti.func
def _fluxes_component(c: ti.template(), q: ti.template(), nu: ti.template(), u: ti.template(),
                      v: ti.template(), w: ti.template(), eps: ti.template(),
                      eps_old: ti.template(), bc, h, rho, mu, phi_x: ti.template(),
                      phi_y: ti.template(), phi_z: ti.template()):
    for d in ti.static(range(3)):
        phi = ti.static((phi_x, phi_y, phi_z)[d])
        for J in ti.grouped(phi):
            if ti.static(d == c):
                phi[J] = _flux_along(c, q, nu, u, v, w, eps, eps_old, J, bc, h[c], rho, mu)
            else:
                phi[J] = _flux_across(c, d, q, nu, u, v, w, eps, eps_old, J, bc, h[d], rho, mu)


@ti.kernel
def _fluxes(u: ti.template(), v: ti.template(), w: ti.template(), nu_x: ti.template(),
            nu_y: ti.template(), nu_z: ti.template(), eps: ti.template(), eps_old: ti.template(),
            bc: _BC, hx: float, hy: float, hz: float, rho: float, mu: float, pxx: ti.template(),
            pxy: ti.template(), pxz: ti.template(), pyx: ti.template(), pyy: ti.template(),
            pyz: ti.template(), pzx: ti.template(), pzy: ti.template(), pzz: ti.template()):
    """The momentum fluxes Phi_d of u^n through every control-volume face, once each (module
    docstring, "Momentum fluxes"): p<c><d> for component c across direction d (pxy: u across
    y), indexed by the c-face index whose upper CV face it is (index -1 along d: the lower face
    of index 0), so each flux is computed once and the two control volumes sharing it read the
    same bits. Reads u, v, w, nu_* (the added diffusivity of _diffusivity), eps, eps_old;
    writes pxx .. pzz."""
    h = ti.Vector([hx, hy, hz])
    _fluxes_component(0, u, nu_x, u, v, w, eps, eps_old, bc, h, rho, mu, pxx, pxy, pxz)
    _fluxes_component(1, v, nu_y, u, v, w, eps, eps_old, bc, h, rho, mu, pyx, pyy, pyz)
    _fluxes_component(2, w, nu_z, u, v, w, eps, eps_old, bc, h, rho, mu, pzx, pzy, pzz)


@ti.func
def _predict_component(c: ti.template(), q: ti.template(), phi_x: ti.template(),
                       phi_y: ti.template(), phi_z: ti.template(), beta: ti.template(),
                       bv: ti.template(), fib: ti.template(), has_ib: ti.template(),
                       eps: ti.template(), eps_old: ti.template(), eps_u: ti.template(),
                       p: ti.template(), bc, h, rho, gc, dt, u_in, qs: ti.template()):
    n = eps.shape[c]
    for K in ti.grouped(qs):
        I = _periodic_face(bc, c, K, n)
        kind = _face_kind(bc, c, I, n)
        ef = _face_eps(eps, c, I, bc)
        val = 0.0
        if kind == WALL or kind == SLIP:
            val = 0.0
        elif kind == INFLOW:
            val = u_in / ef
        else:
            # sum_d (Phi_d(upper) - Phi_d(lower))/h_d: the momentum leaving the control volume
            div = 0.0
            for d in ti.static(range(3)):
                phi = ti.static((phi_x, phi_y, phi_z)[d])
                div += (phi[I] - phi[I - _unit(d)]) / h[d]
            rhs = _face_eps(eps_u, c, I, bc) * rho * q[I] / dt - div \
                + ef * (rho * gc - _grad_p(p, c, I, h[c], bc)) + bv[I]
            if ti.static(has_ib):
                rhs += fib[I]
            val = rhs / (_face_eps(eps_old, c, I, bc) * rho / dt + beta[I])
        qs[K] = val


@ti.kernel
def _predict(u: ti.template(), v: ti.template(), w: ti.template(), pxx: ti.template(),
             pxy: ti.template(), pxz: ti.template(), pyx: ti.template(), pyy: ti.template(),
             pyz: ti.template(), pzx: ti.template(), pzy: ti.template(), pzz: ti.template(),
             eps: ti.template(), eps_old: ti.template(), eps_u: ti.template(), p: ti.template(),
             beta_x: ti.template(), beta_y: ti.template(), beta_z: ti.template(),
             bv_x: ti.template(), bv_y: ti.template(), bv_z: ti.template(), fx: ti.template(),
             fy: ti.template(), fz: ti.template(), has_ib: ti.template(), bc: _BC, hx: float,
             hy: float, hz: float, rho: float, gx: float, gy: float, gz: float, dt: float,
             u_in: float, u_star: ti.template(), v_star: ti.template(), w_star: ti.template()):
    """Predictor (step 1). Reads u, v, w, pxx .. pzz (the fluxes of _fluxes), eps, eps_old, eps_u, p,
    beta_*, bv_*, f_ib_* (if has_ib); writes u_star, v_star, w_star (boundary faces: wall 0,
    inflow u_in/eps_f)."""
    h = ti.Vector([hx, hy, hz])
    _predict_component(0, u, pxx, pxy, pxz, beta_x, bv_x, fx, has_ib, eps, eps_old, eps_u, p,
                       bc, h, rho, gx, dt, 0.0, u_star)
    _predict_component(1, v, pyx, pyy, pyz, beta_y, bv_y, fy, has_ib, eps, eps_old, eps_u, p,
                       bc, h, rho, gy, dt, 0.0, v_star)
    _predict_component(2, w, pzx, pzy, pzz, beta_z, bv_z, fz, has_ib, eps, eps_old, eps_u, p,
                       bc, h, rho, gz, dt, u_in, w_star)


@ti.func
def _coeff_component(c: ti.template(), eps: ti.template(), eps_old: ti.template(),
                     beta: ti.template(), rho, dt, bc, a: ti.template()):
    n = eps.shape[c]
    for K in ti.grouped(a):
        I = _periodic_face(bc, c, K, n)
        ef = _face_eps(eps, c, I, bc)
        a[K] = ef * ef / (_face_eps(eps_old, c, I, bc) * rho / dt + beta[I])


@ti.kernel
def _assemble(eps: ti.template(), eps_old: ti.template(), u_star: ti.template(),
              v_star: ti.template(), w_star: ti.template(), beta_x: ti.template(),
              beta_y: ti.template(), beta_z: ti.template(), bc: _BC, hx: float, hy: float,
              hz: float, rho: float, dt: float, a_x: ti.template(), a_y: ti.template(),
              a_z: ti.template(), b: ti.template(), pc: ti.template()):
    """Pressure-correction problem (step 2): A_f = eps_f^2/(eps_old_f rho/dt + beta_f),
    b = D(eps_f u*) + (eps - eps_old)/dt, p' = 0 (start value).
    Reads eps, eps_old, u_star, v_star, w_star, beta_*; writes a_x, a_y, a_z, b, pc."""
    h = ti.Vector([hx, hy, hz])
    _coeff_component(0, eps, eps_old, beta_x, rho, dt, bc, a_x)
    _coeff_component(1, eps, eps_old, beta_y, rho, dt, bc, a_y)
    _coeff_component(2, eps, eps_old, beta_z, rho, dt, bc, a_z)
    for I in ti.grouped(b):
        b[I] = _div_cell(eps, u_star, v_star, w_star, h, I, bc) + (eps[I] - eps_old[I]) / dt
        pc[I] = 0.0


@ti.func
def _div_cell(eps: ti.template(), u: ti.template(), v: ti.template(), w: ti.template(), h, I, bc):
    """D(eps_f u) of cell I, 1/s."""
    s = 0.0
    for c in ti.static(range(3)):
        f = ti.static((u, v, w)[c])
        e = _unit(c)
        s += (_face_eps(eps, c, I + e, bc) * f[I + e] - _face_eps(eps, c, I, bc) * f[I]) / h[c]
    return s


@ti.func
def _correct_component(c: ti.template(), qs: ti.template(), eps: ti.template(),
                       eps_old: ti.template(), beta: ti.template(), pc: ti.template(), bc, h,
                       rho, dt, q: ti.template()):
    n = eps.shape[c]
    for K in ti.grouped(q):
        I = _periodic_face(bc, c, K, n)
        kind = _face_kind(bc, c, I, n)
        val = qs[I]
        if kind == -1 or kind == OPEN:
            val -= _face_eps(eps, c, I, bc) / (_face_eps(eps_old, c, I, bc) * rho / dt + beta[I]) \
                * _grad_p(pc, c, I, h[c], bc)
        q[K] = val


@ti.kernel
def _correct(u_star: ti.template(), v_star: ti.template(), w_star: ti.template(),
             eps: ti.template(), eps_old: ti.template(), beta_x: ti.template(),
             beta_y: ti.template(), beta_z: ti.template(), pc: ti.template(), bc: _BC,
             hx: float, hy: float, hz: float, rho: float, dt: float, u: ti.template(),
             v: ti.template(), w: ti.template(), p: ti.template(), eps_u: ti.template()):
    """Correction (step 3): u = u* - C_f G p' on predicted faces (u = u* on fixed ones),
    C_f = eps_f/(eps_old_f rho/dt + beta_f); p += p'; eps_u <- eps_old (the volume fraction the
    new u's momentum is counted with). Reads u_star, v_star, w_star, eps, eps_old, beta_*, pc;
    writes u, v, w, eps_u; updates p."""
    h = ti.Vector([hx, hy, hz])
    _correct_component(0, u_star, eps, eps_old, beta_x, pc, bc, h, rho, dt, u)
    _correct_component(1, v_star, eps, eps_old, beta_y, pc, bc, h, rho, dt, v)
    _correct_component(2, w_star, eps, eps_old, beta_z, pc, bc, h, rho, dt, w)
    for I in ti.grouped(p):
        p[I] += pc[I]
        eps_u[I] = eps_old[I]


@ti.func
def _momentum_component(c: ti.template(), q: ti.template(), eps_u: ti.template(), bc,
                        out: ti.template()):
    n = eps_u.shape[c]
    for K in ti.grouped(q):
        kind = _face_kind(bc, c, K, n)
        seam = bc[2 * c] == PERIODIC and K[c] == n  # face n is face 0: counted once
        if (kind == -1 or kind == OPEN) and not seam:
            out[c] += _face_eps(eps_u, c, K, bc) * q[K]


@ti.kernel
def _momentum(u: ti.template(), v: ti.template(), w: ti.template(), eps_u: ti.template(),
              bc: _BC, out: ti.template()):
    """out[c] = sum over the c-faces with a momentum equation of eps_u,f q_f (m/s; times
    rho V_c: the gas momentum the scheme conserves). Reads u, v, w, eps_u; writes out."""
    for c in ti.static(range(3)):
        out[c] = 0.0
    _momentum_component(0, u, eps_u, bc, out)
    _momentum_component(1, v, eps_u, bc, out)
    _momentum_component(2, w, eps_u, bc, out)


@ti.func
def _is_wall(code):
    return code == WALL or code == SLIP


@ti.func
def _momentum_faces(bc, c: ti.template(), n):
    """(first, last): the indices along c of the c-faces with a momentum equation."""
    first, last = 1, n
    if bc[2 * c] == PERIODIC or bc[2 * c] == OPEN:
        first = 0
    if bc[2 * c + 1] != OPEN:
        last = n - 1
    return first, last


@ti.kernel
def _wall_force(phi0: ti.template(), phi1: ti.template(), phi2: ti.template(), phi3: ti.template(),
                phi4: ti.template(), phi5: ti.template(), phi6: ti.template(), phi7: ti.template(),
                phi8: ti.template(), p: ti.template(), eps: ti.template(), bc: _BC, hx: float,
                hy: float, hz: float, rho: float, gx: float, gy: float, gz: float, active: ti.i32,
                out: ti.template()):
    """out[3 + c] = the walls' force on gas and beads along c over the last flow step, N
    (FlowSolver.wall_force has the sums); 0 unless active (no flow step yet). Reads _phi0.._phi8
    (the predictor's fluxes), p, eps; writes out[3:6]. Each sum is a parallel loop over one
    wall's plane (an empty range where the face is not a wall)."""
    phis = ti.static((phi0, phi1, phi2, phi3, phi4, phi5, phi6, phi7, phi8))
    h = ti.Vector([hx, hy, hz])
    g = ti.Vector([gx, gy, gz])
    n = ti.Vector([eps.shape[0], eps.shape[1], eps.shape[2]])
    area = ti.Vector([hy * hz, hx * hz, hx * hy])
    for c in ti.static(range(3)):
        out[3 + c] = 0.0
    for c in ti.static(range(3)):
        first, last = _momentum_faces(bc, c, n[c])
        for d in ti.static(range(3)):
            for side in ti.static(range(2)):
                # the CV faces of the c-momentum on the wall across d: along d one index (the
                # first CV face below face `first`, or the one above `last`, for d == c; the
                # wall's edge for d != c), along c the faces with an equation
                lo = ti.Vector([0, 0, 0])
                hi = n
                hi[c] += 1
                if ti.static(d != c):
                    lo[c] = first
                    hi[c] = last + 1
                k = 0
                if ti.static(d == c):
                    k = first - 1 if side == 0 else last
                else:
                    k = -1 if side == 0 else n[d] - 1
                lo[d] = k
                hi[d] = k + 1
                if not active or not _is_wall(bc[2 * d + side]) or first > last:
                    hi[d] = lo[d]
                sign = 1.0 if side == 0 else -1.0
                for I in ti.grouped(ti.ndrange((lo[0], hi[0]), (lo[1], hi[1]), (lo[2], hi[2]))):
                    out[3 + c] += sign * area[d] * phis[3 * c + d][I]
        for side in ti.static(range(2)):
            # the pressure at the wall: p of the cell beside it, the gas's weight and the beads'
            # pressure force in the half cell between them
            lo = ti.Vector([0, 0, 0])
            hi = n
            b = 0 if side == 0 else n[c] - 1
            lo[c] = b
            hi[c] = b + 1
            if not active or not _is_wall(bc[2 * c + side]):
                hi[c] = lo[c]
            for I in ti.grouped(ti.ndrange((lo[0], hi[0]), (lo[1], hi[1]), (lo[2], hi[2]))):
                gp = 0.0
                if n[c] > 1:
                    J = I
                    J[c] = 1 if side == 0 else n[c] - 2
                    gp = (p[J] - p[I]) / h[c] if side == 0 else (p[I] - p[J]) / h[c]
                half = 0.5 * h[c] * (eps[I] * rho * g[c] + (1.0 - eps[I]) * gp)
                if side == 0:
                    out[3 + c] += area[c] * (p[I] - half)
                else:
                    out[3 + c] += area[c] * (-p[I] - half)


@ti.kernel
def _max_div(eps: ti.template(), eps_old: ti.template(), u: ti.template(), v: ti.template(),
             w: ti.template(), bc: _BC, hx: float, hy: float, hz: float, dt: float,
             out: ti.template()):
    """out[None] = max over cells of |D(eps_f u) + (eps - eps_old)/dt|.
    Reads eps, eps_old, u, v, w; writes out."""
    h = ti.Vector([hx, hy, hz])
    out[None] = 0.0
    for I in ti.grouped(eps):
        r = _div_cell(eps, u, v, w, h, I, bc) + (eps[I] - eps_old[I]) / dt
        ti.atomic_max(out[None], ti.abs(r))


@ti.kernel
def _max_diff(a: ti.template(), b: ti.template(), out: ti.template()):
    """out[None] = max over cells of |a - b|. Reads a, b; writes out."""
    out[None] = 0.0
    for I in ti.grouped(a):
        ti.atomic_max(out[None], ti.abs(a[I] - b[I]))


# ----------------------------------------------------------------------------- the solver

class FlowSolver:
    """Gas momentum + continuity step on a Grid (module docstring).

    grid: the Grid (fields allocated there); rho: gas density, kg/m^3; mu: viscosity, Pa s;
    gravity: (gx, gy, gz), m/s^2; walls: the box faces that are walls (the others are open,
    p = 0); inflow: None, a superficial velocity U (m/s) or a ramp [[t, U], ...] entering
    through z-; solver: "jacobi" | "cg" | "mgpcg"; tol: relative residual of the pressure
    solve; max_iter: its iteration cap; free_slip: False, True (every wall) or the wall faces
    that are free-slip for the gas. The grid's periodic axes (Grid(periodic=...)) wrap; their
    faces must not be walls.
    """

    def __init__(self, grid, rho: float, mu: float, gravity=GRAVITY,
                 walls=("x-", "x+", "y-", "y+", "z-"), inflow=None, solver: str = "mgpcg",
                 tol: float = 1e-8, max_iter: int = 500, free_slip=False):
        periodic = tuple(getattr(grid, "periodic", ()))
        self.grid = grid
        self.rho, self.mu = float(rho), float(mu)
        if not self.rho > 0.0 or self.mu < 0.0:
            raise ValueError(f"rho = {rho}, mu = {mu}: need rho > 0, mu >= 0")
        self.gravity = tuple(float(x) for x in gravity)
        walls = set(walls)
        unknown = sorted(walls - set(FACES))
        if unknown:
            raise ValueError(f"walls: unknown face(s) {unknown}; allowed {list(FACES)}")
        slip = set(walls if free_slip is True else (free_slip or ()))
        if slip - walls:
            raise ValueError(f"free_slip: {sorted(slip - walls)} are not walls")
        both = sorted(f for f in walls if FACES.index(f) // 2 in periodic)
        if both:
            raise ValueError(f"walls {both} lie on periodic axes")
        self.inflow = inflow
        codes = []
        for face in FACES:
            if FACES.index(face) // 2 in periodic:
                codes.append(PERIODIC)
            elif face == "z-" and inflow is not None:
                codes.append(INFLOW)
            elif face in walls:
                codes.append(SLIP if face in slip else WALL)
            else:
                codes.append(OPEN)
        self.bc_codes = tuple(codes)
        self.bc = {f: ("wall", "free-slip", "open", "inflow", "periodic")[k] for f, k in zip(FACES, codes)}
        self.tol, self.max_iter = float(tol), int(max_iter)
        bc = {f: ("dirichlet", 0.0) for f, k in zip(FACES, codes) if k == OPEN}
        self.pressure = PressureSolver(grid.shape, grid.h, bc=bc, method=solver, periodic=periodic)
        # _out, _mom and the predictor's scratch: the added diffusivity _nu (m^2/s) per face and
        # direction, the momentum fluxes _phi through the control-volume faces (layout.flow_fields)
        allocate(self, flow_fields(grid.shape))
        self._nu = tuple(getattr(self, f"_nu{c}") for c in range(3))
        self._phi = [getattr(self, f"_phi{k}") for k in range(9)]
        self.last_dt = None
        self._dt_prev = None  # dt of the flow step that produced u (None: no such step)
        self._dt_warned = False

    # ------------------------------------------------------------------ the step
    def _ib_fields(self):
        g = self.grid
        if g.has_ib:
            return g.f_ib_x, g.f_ib_y, g.f_ib_z
        return g.beta_x, g.beta_y, g.beta_z  # placeholders, not read (has_ib = False)

    def _check_dt(self, dt: float):
        """Warn once when dt differs from the flow step that produced u while eps changes in
        time (eps_u != eps_old): the free-stream exactness assumes a constant flow step (module
        docstring); the momentum balance does not."""
        prev = self._dt_prev
        if self._dt_warned or prev is None or abs(dt - prev) <= 1e-12 * max(dt, prev):
            return
        g = self.grid
        _max_diff(g.eps_u, g.eps_old, self._out)
        diff = float(self._out[None])
        if diff > 0.0:
            self._dt_warned = True
            warnings.warn(f"FlowSolver: dt = {dt:.6g} s differs from the previous flow step's "
                          f"{prev:.6g} s while the voidage changes in time (max |eps_u - eps_old| = "
                          f"{diff:.3g}): a uniform flow is then kept only to O(1 - dt/dt_prev); "
                          "keep the flow step constant (the momentum balance holds either way)",
                          RuntimeWarning, stacklevel=3)

    def predict(self, dt: float, t: float = 0.0):
        """Step 1: u*, v*, w* into grid.u_star.. (inflow faces at U(t + dt)). Warns once when dt
        is not the previous flow step's while eps_u != eps_old (module docstring)."""
        self._check_dt(float(dt))
        g = self.grid
        bc = ti.Vector(self.bc_codes, ti.i32)
        _diffusivity(g.u, g.v, g.w, bc, *g.h, self.mu / self.rho, float(dt), *self._nu)
        _fluxes(g.u, g.v, g.w, *self._nu, g.eps, g.eps_old, bc, *g.h, self.rho, self.mu, *self._phi)
        self.predict_again(dt, t)

    def predict_again(self, dt: float, t: float = 0.0):
        """Step 1 with the momentum fluxes of the last predict() (the immersed boundary's forcing
        passes change only f_ib, not u^n, eps or eps_old that the fluxes are made of): the bits
        of predict() at a third of its loops. Call it only after predict() with the same dt."""
        g = self.grid
        bc = ti.Vector(self.bc_codes, ti.i32)
        _predict(g.u, g.v, g.w, *self._phi, g.eps, g.eps_old, g.eps_u, g.p, g.beta_x, g.beta_y,
                 g.beta_z, g.bv_x, g.bv_y, g.bv_z, *self._ib_fields(), g.has_ib, bc, *g.h, self.rho,
                 *self.gravity, float(dt), inflow_velocity(self.inflow, t + dt), g.u_star, g.v_star,
                 g.w_star)

    def assemble(self, dt: float):
        """Step 2's set-up: A_f, b and p' = 0 into the pressure solver's fields."""
        g, s = self.grid, self.pressure
        _assemble(g.eps, g.eps_old, g.u_star, g.v_star, g.w_star, g.beta_x, g.beta_y, g.beta_z,
                  ti.Vector(self.bc_codes, ti.i32), *g.h, self.rho, float(dt), s.a_x, s.a_y, s.a_z, s.b,
                  s.p)

    def correct(self, dt: float):
        """Step 3: u = u* - C_f G p', p += p', eps_u <- eps_old (after the pressure solve)."""
        g, s = self.grid, self.pressure
        _correct(g.u_star, g.v_star, g.w_star, g.eps, g.eps_old, g.beta_x, g.beta_y, g.beta_z, s.p,
                 ti.Vector(self.bc_codes, ti.i32), *g.h, self.rho, float(dt), g.u, g.v, g.w, g.p, g.eps_u)
        self._dt_prev = float(dt)

    def project(self, dt: float, t: float = 0.0):
        """Steps 2-3: solve for p', correct u, v, w and p. Returns (iterations, rel_residual).
        Raises pressure.SolverNotConverged when the solve misses tol."""
        self.assemble(dt)
        iters, res = self.pressure.solve(tol=self.tol, max_iter=self.max_iter)
        self.correct(dt)
        self.last_dt = float(dt)
        return iters, res

    def step(self, dt: float, t: float = 0.0):
        """One flow step t -> t + dt (grid.eps_old, eps, beta_*, bv_* set by the caller; eps_u is
        the previous step's eps_old, which the correction leaves there: a caller that writes
        eps_old by hand writes eps_u too). dt should be the previous step's (a uniform flow is kept
        exactly only then; predict warns otherwise, module docstring).
        Returns (iterations, rel_residual) of the pressure solve."""
        self.predict(dt, t)
        return self.project(dt, t)

    # ------------------------------------------------------------------ host helpers
    def set_uniform(self, velocity=(0.0, 0.0, 0.0), pressure: float = 0.0, eps=None,
                    t: float = 0.0):
        """Every face velocity = velocity (m/s), then the boundary values (walls 0, inflow
        U(t)/eps_f); p = pressure (Pa); eps, eps_old and eps_u = eps when given. Starts a new
        history: the next step's dt is not compared with an earlier one."""
        g = self.grid
        self._dt_prev = None
        if eps is not None:
            g.eps.fill(float(eps))
            g.eps_old.fill(float(eps))
            g.eps_u.fill(float(eps))
        g.p.fill(float(pressure))
        e = g.eps.to_numpy()
        for c, f in enumerate((g.u, g.v, g.w)):
            a = np.full(g.face_shapes[c], float(velocity[c]))
            for side, sl in ((0, 0), (1, -1)):
                code = self.bc_codes[2 * c + side]
                idx = [slice(None)] * 3
                idx[c] = sl
                if code in (WALL, SLIP):
                    a[tuple(idx)] = 0.0
                elif code == INFLOW:
                    a[tuple(idx)] = inflow_velocity(self.inflow, t) / e[:, :, 0]
            f.from_numpy(a)

    def velocity_at_cell_centres(self) -> np.ndarray:
        """(nx, ny, nz, 3) numpy array: the mean of each cell's two faces per component."""
        g = self.grid
        u, v, w = g.u.to_numpy(), g.v.to_numpy(), g.w.to_numpy()
        return np.stack([0.5 * (u[1:] + u[:-1]), 0.5 * (v[:, 1:] + v[:, :-1]),
                         0.5 * (w[:, :, 1:] + w[:, :, :-1])], axis=-1)

    def max_divergence(self, dt: float | None = None) -> float:
        """max over cells of |D(eps_f u) + (eps - eps_old)/dt|, 1/s (dt: the last step's)."""
        dt = self.last_dt if dt is None else float(dt)
        if dt is None:
            raise ValueError("max_divergence: no step taken yet; pass dt")
        g = self.grid
        _max_div(g.eps, g.eps_old, g.u, g.v, g.w, ti.Vector(self.bc_codes, ti.i32), *g.h, dt, self._out)
        return float(self._out[None])

    def momentum(self) -> np.ndarray:
        """The gas's total momentum per axis, N s: rho V_c sum_f eps_u,f q_f over the faces with a
        momentum equation (interior, open, a periodic axis's face 0 once; not the walls and the
        inflow plate), the sum the predictor's time derivative conserves (module docstring)."""
        g = self.grid
        _momentum(g.u, g.v, g.w, g.eps_u, ti.Vector(self.bc_codes, ti.i32), self._mom)
        return self.rho * g.cell_volume * self._mom.to_numpy()[:3]

    def wall_force(self) -> np.ndarray:
        """The force per axis (N) the walls (the box faces in ``walls``, no-slip or free-slip)
        exerted on gas and beads over the last flow step, as the scheme defines it: with it, the
        total momentum changes in that step by ``(M_beads + rho sum_c eps_c V_c) g dt + F_wall dt``
        (plus the beads' contact forces with the walls, which the DEM owns).

        Summing the predictor and the correction over the c-faces with a momentum equation, the
        time derivative gives the change of :meth:`momentum`; the flux divergence telescopes
        (each CV face's flux is read by both CVs beside it) and leaves the outer CV faces; the
        pressure term is split as -eps_f (G p)_f = -(G p)_f + (1 - eps_f) (G p)_f, the second the
        reaction of the beads' pressure force (coupling/exchange.py), the first telescoping along
        c; gravity eps_f rho g sums to rho g (sum_c eps_c - the half cells beside the fixed
        faces) V_c; the drag cancels against the beads'. Per wall, summed over the wall's
        columns of cells (A_c = V_c/h_c the face area, cell 0 the one beside the wall, p^{n+1},
        eps = eps^{n+1} and the fluxes Phi of u^n, eps, eps_old of that step), for c normal to it,
        a wall at c- and one at c+ (N = n_c - 1 the cell beside it; (G p)_f = (p_f - p_{f-1})/h_c)::

            F_c += A_c [ Phi_cc(cell 0) + p_0 - (h_c/2) (eps_0 rho g_c + (1 - eps_0) (G p)_1)]
            F_c += A_c [-Phi_cc(cell N) - p_N - (h_c/2) (eps_N rho g_c + (1 - eps_N) (G p)_N)]

        Phi_cc at the centre of cell 0 (the lower CV face of the first interior face: advective
        rho M qbar with M = F_1/2, qbar = q_1/2, and the viscous and added-diffusion flux, q = 0 on
        the wall face); p_0 the end of the telescoped -G p; eps_0 rho g_c h_c/2 the weight of the
        gas in the half cell beside the wall, which holds no unknown (the wall carries it);
        (1 - eps_0) (G p)_1 h_c/2 the beads' pressure force in that half cell, which the exchange
        takes with the first interior face's gradient and no gas equation pays ((G p)_1 = 0 with
        one cell along c). For each tangential component c' (a wall across d = c, c' != c)::

            F_c' += A_c Phi_c'c(wall edge)

        the flux through the CV faces on the wall: no advective part (F_c = 0 on the wall), the
        wall shear (no-slip ghost -q) or 0 (free-slip ghost q). Open faces, the inflow plate and
        periodic seams are not walls and are not counted (a periodic axis leaves nothing; an open
        face or the plate passes momentum in or out). Exact (to round-off) while no cell is
        clamped at eps_min (the beads' pressure complement holds only then).

        A diagnostic, not part of a step: it reads the predictor's fluxes (scratch that stays
        until the next predict), grid.p and grid.eps, so call it after a flow step and before
        the next one (between the two, as the series writer does); zero before the first flow
        step since :meth:`set_uniform` (no impulse yet). One read of the device (:meth:`budget`)."""
        return self.budget()[1]

    def budget(self) -> tuple:
        """(:meth:`momentum`, :meth:`wall_force`) in one read of the device: what a series row
        needs to check a run's momentum balance."""
        g = self.grid
        bc = ti.Vector(self.bc_codes, ti.i32)
        _momentum(g.u, g.v, g.w, g.eps_u, bc, self._mom)
        _wall_force(*self._phi, g.p, g.eps, bc, *g.h, self.rho, *self.gravity, int(self._dt_prev is not None),
                    self._mom)
        out = self._mom.to_numpy()
        return self.rho * g.cell_volume * out[:3], out[3:]

    def pressure_drop(self) -> float:
        """p on the z- face minus p on the z+ face, Pa (what a manometer across the column reads,
        the gas's own weight included). An open face holds p = 0 by its boundary condition; on
        another face p is the mean over the nearest cell plane plus the gas's hydrostatic head
        over the half cell between them, p_face = p_c -+ rho g_z h_z/2: no drag acts in that half
        cell, the exchange folds it onto the first interior face (coupling/exchange.py)."""
        pm = self.grid.p.to_numpy().mean(axis=(0, 1))
        head = 0.5 * self.rho * self.gravity[2] * self.grid.h[2]
        bottom = 0.0 if self.bc["z-"] == "open" else pm[0] - head
        top = 0.0 if self.bc["z+"] == "open" else pm[-1] + head
        return float(bottom - top)

    def boundary_flux(self, face: str) -> float:
        """Outward volumetric gas flux through a box face, sum eps_f u_n A_f, m^3/s."""
        if face not in FACES:
            raise ValueError(f"face {face!r} not one of {list(FACES)}")
        g = self.grid
        c, side = FACES.index(face) // 2, FACES.index(face) % 2
        q = (g.u, g.v, g.w)[c].to_numpy()
        e = g.eps.to_numpy()
        idx = [slice(None)] * 3
        idx[c] = -1 if side else 0
        area = g.cell_volume / g.h[c]
        flux = float(np.sum(q[tuple(idx)] * e[tuple(idx)]) * area)
        return flux if side else -flux
