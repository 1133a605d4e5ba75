"""DEM numerical constants shared by the scene loader (sizes, memory) and the kernels."""

SKIN = 0.1   # contact-detection skin, fraction of the smallest diameter (laws.contact_window)
VSKIN = 0.2  # neighbour-list skin, fraction of the smallest diameter
NEIGHBOURS = 32  # neighbour-list entries per bead


def cell_reach(d_max: float, d_min: float) -> float:
    """Smallest binning cell (m): the largest pair distance a neighbour list must see."""
    return d_max + (SKIN + VSKIN) * d_min
PAIRS_PER_BEAD = 16  # capacity of the pair store (half-list pairs), per bead of capacity
