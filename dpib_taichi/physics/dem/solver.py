"""The DEM: soft-sphere beads with contact history, box walls, periodic sides and an optional
intruder, on Taichi fields (Xu et al. 2013, Eqs. 1-4).

:class:`DEM` is the one class the model builds. It is composed of one part per concern, each
in its own module with the fields it owns and the kernels that use them:

    state.py        the bead fields, load, arrays, the checkpoint, the reorder into cell order
    cells.py        the binning cells, their order (the beads' memory order), bin and its scan
    lists.py        the half neighbour lists, their margin, the contact-history slots
    forces.py       bead-bead, bead-wall and bead-intruder contacts in a fixed-order sum
    integration.py  velocity Verlet: kick-drift, step, the fused advance, prime
    guards.py       the failure flags, the state checks, escapes, the energy sums

Beside them: laws.py, the contact law (pure functions); constants.py, the sizes and margins the
scene loader shares, and FACES; placement.py, the initial bead sets of the scene loader.

One step: kick_drift (v += dt/2 F/m, x += dt v, and the rebuild test), a list build when one
is called for (sync the history to the slots, bin, build), forces (two passes, then the second
half kick). Every bead's force sum has a fixed order, so the beads' bits do not depend on the
thread count, the memory order or the list margin (the intruder's contact sum runs over the
beads in memory order, so its last bits follow that order: cells.py).

Run-time values (bead count, box, walls, contact parameters, grid) live in small fields, so one
compiled instance serves any scene that fits its capacities.
"""

import taichi as ti

from .cells import Cells, scan_blocks
from .constants import FACES, NEIGHBOURS, SKIN, cell_reach
from .forces import Forces
from .guards import Guards
from .integration import Integration
from .lists import NeighbourLists
from .state import BeadState


@ti.data_oriented
class DEM(BeadState, Cells, NeighbourLists, Forces, Integration, Guards):
    """All bead fields (allocated once, for ``capacity`` beads) and the DEM kernels.

    cell_capacity: binning cells at most; slots: contact-history slots per bead (the most
    contacts with history a bead may own); neighbours: list entries per bead.
    ext_force: allocate f_ext (gas forces, added to every step's force).
    body: a physics.intruder.Intruder in contact with the beads and walls (None: no intruder,
    no intruder fields or code).
    periodic: compile the periodic side boundaries (configure() names the axes).
    reduce_blocks: the block sizes of the intruder's contact sum, level by level (None: the
    arch's, forces.REDUCE_BLOCKS_CPU or _GPU).
    """

    def __init__(self, capacity: int, cell_capacity: int, slots: int = 16, ext_force: bool = False,
                 neighbours: int = NEIGHBOURS, body=None, periodic: bool = False, reduce_blocks=None):
        N, C, S, NB = int(capacity), int(cell_capacity), int(slots), int(neighbours)
        self.capacity, self.cell_capacity, self.slots, self.max_neighbours = N, C, S, NB
        self.has_ext = bool(ext_force)
        self.body = body
        self.has_body = body is not None
        self.has_periodic = bool(periodic)
        self.scan_sizes = scan_blocks()
        if self.has_periodic and self.has_body:
            raise ValueError("periodic side boundaries with an intruder are not supported")
        self._alloc_state(N)
        self._alloc_lists(N, S, NB)
        self._alloc_forces(N, body, reduce_blocks)
        self._alloc_cells(N, C)
        self._alloc_integration()
        self._alloc_guards()

    def configure(self, box, walls, gravity, law_pp, law_pw, d_max, d_min=None, fixed=False,
                  overlap_limit=0.1, law_pi=None, law_iw=None, periodic=()):
        """Set the run-time parameters; grid cells are at least d_max + LIST_MARGIN d_min wide.

        skin = SKIN * d_min: pairs closer than that are tested for a contact that
        starts inside the coming step (see laws.contact_window).
        law_pp, law_pw, law_pi, law_iw: the contact parameters (k_n, k_t, c_n, c_t, friction) of
        bead-bead, bead-wall, bead-intruder (default law_pp) and intruder-wall (default law_pw).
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
        self.skin[None] = SKIN * d_min
        self._configure_lists(d_min, d_max, periodic=any(per))
        self.d_max[None] = d_max
        self._configure_cells(box, cell_reach(d_max, d_min), per)
        self.gravity[None] = list(gravity)
        for k, face in enumerate(FACES):
            self.wall_on[k] = 1 if face in walls else 0
        laws = (law_pp, law_pw, law_pi or law_pp, law_iw or law_pw)
        for row, law in enumerate(laws):
            for col, val in enumerate((law.k_n, law.k_t, law.c_n, law.c_t, law.friction)):
                self.law[row, col] = val
        self.fixed[None] = 1 if fixed else 0
        self.overlap_limit[None] = overlap_limit
