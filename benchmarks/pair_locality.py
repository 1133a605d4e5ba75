"""How far apart in memory the two beads of a listed pair lie, for each cell order.

    python benchmarks/pair_locality.py [--margin 0.05e-3]

On the benchmark bed of dem_throughput.py (32,768 beads; its cache must exist), the pairs a
half list holds at a list margin of --margin metres beyond contact (default 0.05 mm = 0.1 d, where
the adaptive margin settles on this bed) are found over a cell grid (dem_throughput.pairs_within); each cell
order of physics/dem/solver.cell_order (the order the beads take at a reorder: by cell, each
cell's beads in pid order) gives every bead a memory position, and the script prints the
median, 90th and 99th percentile of |position_i - position_j| over the pairs and the shares
within 512 and beyond 2,048 beads. The force loop reads each partner's state wherever it lies,
so the nearer, the more of it is still in cache (about 450 bytes per bead per step touched: 512
beads ~ 230 KiB, under a 512 KiB L2). Geometry only: no Taichi kernel runs.
"""
import argparse
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))


def memory_position(cc, grid, order):
    """Each bead's index after a reorder in the given cell order (cells, then pid within a cell)."""
    from dpib_taichi.physics.dem.solver import cell_indices
    c = cell_indices(grid, cc, order)
    pos = np.empty(len(c), np.int64)
    pos[np.lexsort((np.arange(len(c)), c))] = np.arange(len(c))
    return pos


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--margin", type=float, default=0.05e-3)
    a = ap.parse_args(argv)
    from dpib_taichi.physics.dem.solver import cell_order
    sys.path.insert(0, HERE)
    import dem_throughput as B
    bed = B.bed_path(32768)
    if not os.path.exists(bed):
        raise SystemExit(f"no benchmark bed at {bed}: run python benchmarks/dem_throughput.py once (it builds the bed)")
    st = dict(np.load(bed))
    x, r = st["position"], 0.5 * st["diameter"]
    box = np.asarray(st["box"], dtype=float)
    scene = B.bench_scene(box)
    grid = tuple(int(g) for g in scene.derived["cells"])  # the DEM's binning grid (configure)
    h = box / np.asarray(grid)
    P = np.stack(B.pairs_within(x, r, box, a.margin), axis=1)
    cc = np.minimum((x / h).astype(np.int64), np.asarray(grid) - 1)
    print(f"{len(x)} beads, grid {grid}, {len(P) / len(x):.2f} listed pairs per bead at margin {a.margin:g} m")
    for name, order in (("row-major (x fastest, z slowest)", cell_order(grid, fast=0, curve=False)),
                        ("slabs (columns, row-major)", cell_order(grid, curve=False)),
                        ("Hilbert columns (the code)", cell_order(grid))):
        pos = memory_position(cc, grid, order)
        dist = np.abs(pos[P[:, 0]] - pos[P[:, 1]])
        p50, p90, p99 = np.percentile(dist, [50, 90, 99])
        print(f"  {name:34s} median {p50:6.0f}  p90 {p90:6.0f}  p99 {p99:6.0f}  max {dist.max():6d}   "
              f"within 512: {np.mean(dist <= 512):.3f}  beyond 2048: {np.mean(dist > 2048):.3f}")


if __name__ == "__main__":
    main()
