"""DEM constants shared by the scene loader (sizes, memory) and the kernels.

Importing this module imports no Taichi, so the scene schema and loader can use it.
"""

from ...constants import FACES  # noqa: F401  (the DEM's wall order is the box's face order)

SKIN = 0.1   # contact-detection skin, fraction of the smallest diameter (laws.contact_window)
LIST_MARGIN = 0.3  # the margin (twice a slow bead's allowance, lists.py) at most, fraction of the smallest diameter
LIST_MARGIN_MIN = 0.1  # ... and at least (DEM.adapt_margin chooses in between)
MARGIN_SHORT, MARGIN_LONG, MARGIN_STEP = 20, 50, 1.25  # lists outlived within SHORT steps: widen by STEP
# fast beads (lists.py): a bead that would move its slow allowance (half the margin) within
# FAST_STEPS steps, by |vp| tau + |F/m| tau^2 / 2 with tau = FAST_STEPS dt, is given the
# allowance FAST_ALLOWANCE d_min instead (its own list and its partners' reach that much farther)
FAST_STEPS = 50
FAST_ALLOWANCE = 0.3
# ... for beads of d_max <= FAST_SIZES d_min only: a bead's row holds up to NEIGHBOURS partners,
# and a bead of d_max among beads of d_min at solid fraction 0.6, all fast, has on average about
# 21 within a gap of 2 FAST_ALLOWANCE d_min at d_max = 1.5 d_min, 28 at 2 d_min
FAST_SIZES = 1.5
# what set the rebuild flag (bits): a slow bead, a fast bead moved past its allowance; asked for
# (a reorder, beads taken out); DEM.adapt_margin widens the margin only when a slow bead set it
REBUILD_SLOW, REBUILD_FAST, REBUILD_ASKED = 1, 2, 4
# right after a build every pair within SKIN of contact is listed (the window test's reach)
assert SKIN <= LIST_MARGIN_MIN <= LIST_MARGIN
NEIGHBOURS = 32  # neighbour-list entries per bead


def cell_reach(d_max: float, d_min: float) -> float:
    """Smallest binning cell (m): the farthest a pair of slow beads (margin at most LIST_MARGIN
    d_min) can be apart and be listed; the fast beads' search reaches past it (lists.py)."""
    return d_max + LIST_MARGIN * d_min


PAIRS_PER_BEAD = 16  # capacity of the pair store (half-list pairs), per bead of capacity

# Block sizes, level by level, of the exclusive scans (cell starts, list starts: cells.py) and
# of the intruder's contact sum (forces.py): each block on one thread, then the blocks' totals
# in blocks, ..., the last level on one thread (a fixed order). On the CPU one level of 1024
# (two threads gain nothing from more); on a GPU two levels of 64, so that 2.16 M entries are
# 33,750 threads of 64, then 528, then one thread of 528, instead of 2,110 threads of 1,024 and
# one of 2,110. The scans' sums are integers (the same result in any form); the contact sum's
# last bits follow the form.
SCAN_BLOCKS_CPU = (1024,)
SCAN_BLOCKS_GPU = (64, 64)
REDUCE_BLOCKS_CPU = (1024,)
REDUCE_BLOCKS_GPU = (64, 64)
LEAVING_CAPACITY = 4096  # beads park_escaped takes out in parallel at one guard point (guards.py)


def level_sizes(m: int, blocks) -> list:
    """Entries of each level of a blocked sum of m entries: ceil(m / b1), then ceil(. / b2), ..."""
    out = []
    for b in blocks:
        m = (m + int(b) - 1) // int(b)
        out.append(m)
    return out
N_FLAGS = 6  # failure flags of the guards (guards.py)
