"""DEM constants shared by the scene loader (sizes, memory) and the kernels.

Importing this module imports no Taichi, so the scene schema and loader can use it.
"""

from ...constants import FACES  # noqa: F401  (the DEM's wall order is the box's face order)

SKIN = 0.1   # contact-detection skin, fraction of the smallest diameter (laws.contact_window)
LIST_MARGIN = 0.3  # neighbour lists reach at most this far beyond contact, fraction of the smallest diameter
LIST_MARGIN_MIN = 0.1  # ... and at least this far (DEM.adapt_margin chooses in between)
MARGIN_SHORT, MARGIN_LONG, MARGIN_STEP = 20, 50, 1.25  # lists outlived within SHORT steps: widen by STEP
# right after a build every pair within SKIN of contact is listed (the window test's reach)
assert SKIN <= LIST_MARGIN_MIN <= LIST_MARGIN
NEIGHBOURS = 32  # neighbour-list entries per bead


def cell_reach(d_max: float, d_min: float) -> float:
    """Smallest binning cell (m): the largest pair distance a neighbour list must see."""
    return d_max + LIST_MARGIN * d_min


PAIRS_PER_BEAD = 16  # capacity of the pair store (half-list pairs), per bead of capacity

SCAN_BLOCK = 1024  # entries per block of the exclusive scan (cells.py, lists.py)
REDUCE_BLOCK = 1024  # beads per block of the intruder's contact sum (forces.py)
N_FLAGS = 6  # failure flags of the guards (guards.py)
