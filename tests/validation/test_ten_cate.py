"""Validation of a free intruder in a liquid: the settling sphere of ten Cate et al. 2002.

Reference: A. ten Cate, J. H. Nieuwstad, J. J. Derksen, H. E. A. Van den Akker, "Particle imaging
velocimetry experiments and lattice-Boltzmann simulations on a single sphere settling under
gravity", Phys. Fluids 14 (2002) 4012. A nylon sphere (d = 15 mm, 1120 kg/m^3) released from rest,
its lowest point 120 mm above the floor, on the axis of a closed tank 100 x 100 x 160 mm filled
with silicone oil; the measured peak settling velocity is u_max = (u_max/u_inf) u_inf:

    E2: rho_f = 965 kg/m^3, mu = 0.212 Pa s, u_max = 0.953 x 0.05992 = 0.05710 m/s (Re 4.1)
    E4: rho_f = 960 kg/m^3, mu = 0.058 Pa s, u_max = 0.955 x 0.12839 = 0.12261 m/s (Re 32)

Scenes: scenes/validation/ten_cate_E2.toml, ten_cate_E4.toml (34 x 34 x 54 cells, D/h = 5.09;
the slow tier overrides fluid.cells = [54, 54, 86], D/h = 8.09). The IB settings are the scene
defaults: n_md = 3, r_d = 0.5, and the internal-fluid term from the grid (internal = "grid",
coupling/ib.py); the density ratio 1.16-1.17 is below the ~1.2 limit Uhlmann (2005) gives for
the rigid-body approximation of that term. The model is built with model.build(scene,
reuse=True) and stepped; the peak is the largest downward speed, sampled after every flow step.

Tolerance (the issue's): |u_peak/u_max - 1| < 10% at D/h = 5 (CI), < 5% at D/h = 8 (slow). Each
run must also pass the peak (the speed has fallen again at the end time).

Measured (2-core CPU shared with other work, f64; MEASURED below has the wall times):
    D/h = 5: E2 u_peak = 0.05964 m/s (+4.4%) at t = 1.51 s; E4 0.12515 m/s (+2.1%) at t = 0.96 s
    D/h = 8: E2 0.05963 m/s (+4.4%) at t = 1.50 s;           E4 0.12706 m/s (+3.6%) at t = 0.93 s
    sensitivity, E2 at D/h = 5 (measured with the gas momentum in advective form): half the flow
    step 0.05869 m/s (+2.8%: the explicit coupling's time error is 1.5% at the scene's step);
    r_d = 0.3 instead of 0.5: 0.05432 m/s (-4.9%).
Why the predictor adds no upwinding (E4 is the case that shows it): the sphere drags the oil
along at its own speed, so near the sphere the cell Peclet number is |a| h rho/mu = 0.11 x 2.94e-3
x 960/0.058 = 5 (E4; 0.8 for E2). First-order upwind there would add a numerical viscosity
|a| h/2 = 1.6e-4 m^2/s, 2.7 times the oil's 6.0e-5, in the boundary layer and the wake (it made
E4 miss by -13.5% at D/h = 5). The predictor adds only the numerical diffusion forward Euler
needs (flow.py, "Advection": none where sum_d a_d^2 dt/nu <= 2, i.e. |a| < 0.134 m/s at the E4
step of 6.7 ms, D/h = 5): at D/h = 5 that is some inside the sphere only, where the unforced
internal fluid runs faster than the sphere.
"""
import numpy as np
import pytest

from dpib_taichi.validation.ten_cate import FINE, SCENES, U_MAX, settle  # noqa: F401

# measured u_peak (m/s) and the wall time of the run (2-core CPU, compile included)
MEASURED = {("E2", 5): (0.05964, "106 s"), ("E4", 5): (0.12515, "34 s"),
            ("E2", 8): (0.05963, "659 s, shared CPU"), ("E4", 8): (0.12706, "242 s, shared CPU")}


def _check(case, tol, overrides=()):
    v, t, wall = settle(case, overrides)
    i = int(np.argmax(v))
    print(f"{case} {overrides}: u_peak = {v[i]:.5f} m/s at t = {t[i]:.3f} s, measured "
          f"{U_MAX[case]:.5f}, ratio {v[i] / U_MAX[case]:.4f}, {wall:.1f} s")
    assert np.all(np.isfinite(v))
    assert v[-1] < v[i] and i < len(v) - 1, "the run ends before the peak"
    assert abs(v[i] / U_MAX[case] - 1.0) < tol, (case, v[i], U_MAX[case])


def test_ten_cate_e2_coarse():
    """E2 at D/h = 5: peak within 10% of 0.953 x 0.05992 m/s."""
    _check("E2", 0.10)


def test_ten_cate_e4_coarse():
    """E4 at D/h = 5: peak within 10% of 0.955 x 0.12839 m/s."""
    _check("E4", 0.10)


@pytest.mark.slow
def test_ten_cate_e2_fine():
    """E2 at D/h = 8: peak within 5% of 0.953 x 0.05992 m/s."""
    _check("E2", 0.05, FINE)


@pytest.mark.slow
def test_ten_cate_e4_fine():
    """E4 at D/h = 8: peak within 5% of 0.955 x 0.12839 m/s."""
    _check("E4", 0.05, FINE)
