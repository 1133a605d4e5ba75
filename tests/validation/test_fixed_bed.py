"""Gas through a fixed bed of beads against the Ergun equation.

Reference: Ergun (1952), dP/L = 150 mu (1-eps)^2 U / (eps^3 d^2) + 1.75 rho (1-eps) U^2 / (eps^3 d),
U the superficial velocity. With the paper's drag law (Eq. 9, Ergun branch for eps <= 0.8) the
bead drag per volume is eps times this, and the gas momentum balance -eps dp/dz = drag per
volume + eps rho g gives back Ergun for dp/dz - rho g. Tolerance 5% (the issue), with eps
measured from the beads (the cells' voidage in the bed interior, from the CIC kernel).
Air: rho 1.2 kg/m^3, mu 1.8e-5 Pa s; 0.5 mm beads on a jittered lattice, held fixed.
"""
import pytest

from tests.support import scene_from, started_model

RHO, MU, D = 1.2, 1.8e-5, 5e-4
BOX = [0.006, 0.006, 0.024]
CELLS = [4, 4, 16]  # 1.5 mm cells = 3 bead diameters


def ergun(U, eps):
    return 150 * MU * (1 - eps) ** 2 * U / (eps ** 3 * D ** 2) + 1.75 * RHO * (1 - eps) * U ** 2 / (eps ** 3 * D)


@pytest.mark.parametrize("U", [0.05, 0.10])
def test_fixed_bed_pressure_drop_matches_ergun(U):
    """dP/L in the bed interior (minus the gas's own weight rho g) within 5% of Ergun at the
    measured eps, once the bed gradient is steady (two halves of the run agree to 0.1%)."""
    fluid = dict(density=RHO, viscosity=MU, cells=CELLS, inflow_velocity=U, tolerance=1e-10)
    sc = scene_from(dict(size=BOX, walls=["x-", "x+", "y-", "y+", "z-"]),
                    dict(diameter=D, density=2500.0, count=2000, fixed=True),
                    dict(k_n=100.0, e_n=0.97, e_t=0.33, friction=0.1),
                    dict(end=0.005), fluid=fluid)
    m = started_model(sc)
    grid = m.gas.grid
    h = BOX[2] / CELLS[2]
    top = m.dem.arrays()["position"][:, 2].max() + D / 2
    # interior bed cells: one cell above the floor, two cells below the bed top
    ks = [k for k in range(1, CELLS[2]) if (k + 1) * h < top - 2 * h]
    assert len(ks) >= 2
    grads = []
    for _ in range(2):
        for _ in range(sc.derived["end_steps"] // 2):
            m.step()
        p_z = grid.p.to_numpy().mean(axis=(0, 1))
        grads.append(-(p_z[ks[-1]] - p_z[ks[0]]) / ((ks[-1] - ks[0]) * h) - RHO * 9.81)
    dpdz = grads[-1]
    eps = float(grid.eps.to_numpy().mean(axis=(0, 1))[ks].mean())
    ref = ergun(U, eps)
    print(f"U = {U}: eps = {eps:.4f}, dP/L = {dpdz:.2f} Pa/m (first half {grads[0]:.2f}), Ergun {ref:.2f} Pa/m, "
          f"error {dpdz / ref - 1:+.2%} (cells {ks})")
    assert abs(grads[1] / grads[0] - 1) < 1e-3, "bed pressure gradient not steady"
    assert abs(dpdz / ref - 1) < 0.05
