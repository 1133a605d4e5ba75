"""The staggered (MAC) gas grid: geometry and every gas field, allocated once.

Box [0, Lx] x [0, Ly] x [0, Lz] split into (nx, ny, nz) cells of spacing
h = (Lx/nx, Ly/ny, Lz/nz). Cell (i, j, k) spans [i hx, (i+1) hx] x ... and
its centre is ((i+1/2) hx, (j+1/2) hy, (k+1/2) hz).

Cell-centred fields (nx, ny, nz):
    eps      gas volume fraction epsilon (from the beads; 1 without beads)
    eps_old  epsilon at the previous flow step (for d(eps)/dt in continuity)
    eps_u    the epsilon the gas momentum of u is counted with: the eps_old of the flow step
             that produced u (the time derivative's old coefficient, physics/fluid/flow.py);
             between flow steps it equals eps_old, so code that writes eps_old by hand
             writes eps_u too (normally the same values)
    p        pressure, Pa (includes the hydrostatic part)
    div      scratch: divergence / pressure right-hand side
Face fields, the normal velocity component on the faces normal to each axis:
    u  (nx+1, ny, nz) at x = i hx,      y, z at cell centres
    v  (nx, ny+1, nz) at y = j hy
    w  (nx, ny, nz+1) at z = k hz
    u_star, v_star, w_star  predictor velocities (same shapes)
    beta_x, beta_y, beta_z  drag coefficient per volume on faces, kg/(m^3 s):
        sum_a beta_a W(x_f - x_a) / V_cell, with beta_a = 6 pi mu R_a F(Re, eps)
    bv_x, bv_y, bv_z        beta-weighted bead velocity per volume on faces, kg/(m^2 s^2):
        sum_a beta_a v_a,c W(x_f - x_a) / V_cell (c: the face's component)
    f_ib_x, f_ib_y, f_ib_z  immersed-boundary force density on faces, N/m^3 (intruder)
The drag source in the gas momentum equation is s_p = bv - beta u (semi-implicit
in u: per-face beta and bv). Velocities in m/s, SI everywhere.

Periodic axes (``periodic``, x and/or y): the box wraps along them; face 0 and face n of the
faces normal to such an axis are one face (the arrays keep both; every kernel that writes
face 0 writes face n with the same value), and cell -1 is cell n - 1.
"""
import numpy as np
import taichi as ti

from ..layout import allocate
from .layout import face_shapes, grid_fields


@ti.data_oriented
class Grid:
    """MAC grid fields for one scene; nothing is allocated for a scene without [fluid]."""

    def __init__(self, cells, size, ib: bool = False, periodic=()):
        nx, ny, nz = (int(c) for c in cells)
        self.periodic = tuple(a for a in (0, 1) if "xy"[a] in periodic or a in periodic)
        self.shape = (nx, ny, nz)
        self.size = tuple(float(s) for s in size)
        self.h = tuple(self.size[a] / self.shape[a] for a in range(3))
        self.cell_volume = float(np.prod(self.h))
        self.face_shapes = face_shapes(self.shape)
        self.has_ib = bool(ib)
        allocate(self, grid_fields(self.shape, self.has_ib))
        self.eps.fill(1.0)
        self.eps_old.fill(1.0)
        self.eps_u.fill(1.0)
