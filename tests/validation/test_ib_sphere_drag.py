"""Validation of the immersed boundary (dpib_taichi.coupling.ib): steady drag on a fixed sphere.

Set-up: a fixed sphere of diameter D = 1 cm at D/h = 5 (h = 2 mm, the paper's intruder and
cell), eps = 1, no beads, no gravity; uniform inflow U = 1 m/s through z- (superficial
velocity, tangential no-slip on the plate), open outflow z+ (p = 0), free-slip side walls;
rho = 1 kg/m^3 and mu = rho U D/Re. Started from uniform flow, marched at the explicit
limit of flow_dt (CFL 0.5 with 1.5 U, viscous). Box 40 x 40 x 56 cells (8 D x 8 D x 11.2 D,
the issue's "at least 8 D wide"), sphere on the axis 4 D downstream of the inflow plate
(Re = 50: 64 cells, 12.8 D long, for the longer wake). Forcing: n_md = 3 multi-direct-forcing
passes, markers retracted by r_d = 0.5 h (module docstring of ib.py).

C_D = 2 F_z / (rho U^2 pi D^2/4) with F_z the gas force on the sphere (IBCoupler.step), against
Schiller-Naumann C_D = (24/Re)(1 + 0.15 Re^0.687), tolerance 10%.

Retraction. r_d is the one calibrated number (as in Breugem 2012, who found r_d = 0.3 for
D/h = 12-16 from the same kind of test): at D/h = 5 the three-point kernel's smearing and the
under-resolved boundary layer make the sphere look larger. Measured at Re = 10, 8 D box,
n_md = 3: C_D/C_D,SN = 1.17 with r_d = 0.3 and 1.056 with r_d = 0.5. In a 4.8 D box at Re = 10,
n_md = 3: r_d = 0, 0.3, 0.5, 0.7 give 1.47, 1.25, 1.12, 0.99; single forcing (n_md = 1) gives
1.39 (r_d = 0) and 1.18 (r_d = 0.3) but leaves a 10-11% slip after the step (3% with n_md = 3).
Retraction 0.5 h is used at every Re below.

Confinement. The side walls speed the gas past the sphere and raise the drag, so a confined
C_D is an upper bound of the unbounded one. Width study (r_d = 0.5, n_md = 3, 56 cells long,
sphere 4 D from the inflow), C_D at box widths 4.8 D / 8 D / 11.2 D:
    Re = 10: 4.603 / 4.384 / 4.353 (t = 5 D/U). A fit C = C_inf + k (D/W)^p through the three
             gives p = 3.4 and C_inf = 4.338: the 8 D box is 1.1% above unbounded.
    Re = 1:  33.19 / 29.43 / 28.73 (t = 3 D/U; the widest box 28.59 at 4 D/U, still falling
             slowly). The same fit gives p = 2.9 and C_inf = 28.3 (1.025 of Schiller-Naumann):
             the Stokes-like far field makes the 8 D box 4% too high at Re = 1.
    Re = 50: not measured (the wall effect falls with Re; at most that of Re = 10).
The asserted C_D are the 8 D values, uncorrected: every correction lowers them.

Measured on the 2-core CPU (f64), see MEASURED below. r_d = 0.5 was chosen at Re = 10; CI
runs Re = 50 (38 s; in test_accuracy_quick.py, see below), an independent check; Re = 1 (also independent), Re = 10 (the calibration
point) and the confinement study are marked slow (pytest -m slow).

D/h = 10 (slow, test_drag_dh10): the same box at twice the resolution, r_d = 0.5,
within 5% after a measured confinement correction (see CONFINEMENT below). The set-up lives in
dpib_taichi/validation/ib_drag.py, shared with benchmarks/ib_drag_accuracy.py (C_D against D/h = 4,
5, 8, 10 and run time: benchmarks/results/ib_drag.md).
"""
import pytest

from dpib_taichi.validation import ib_drag as case  # the set-up, shared with benchmarks/
from dpib_taichi.validation.ib_drag import D, H, N_MD, RD, RHO, U, schiller_naumann  # noqa: F401

TOL = 0.10

# measured C_D (40 x 40 x nz box, 8 D wide), wall time of the run (2-core CPU, compile included)
# (slow test_confinement_re10: 94 s; C_D 4.384 vs 4.353; C_D against D/h at Re = 50:
# benchmarks/results/ib_drag.md)
MEASURED = {1: (29.42, "166 s, shared CPU"), 10: (4.351, "59 s"), 50: (1.6096, "45 s")}


def sphere_drag(re, cells=(40, 40, 56), t_end=5.0, z_c=4.0, dh=5.0, rd=RD):
    """March the fixed-sphere flow to t_end D/U; returns (C_D history, steps per D/U, wall s)."""
    r = case.run(re, cells=cells, t_end=t_end, z_c=z_c, dh=dh, rd=rd)
    assert r["slip"] < 0.05 * U  # no-slip held after the projection (measured 3%)
    return r["hist"], r["per_unit"], r["wall_s"]


def _check(re, hist, per_unit):
    cd = hist[-1]
    # steady: under 1% change over the last D/U
    assert abs(cd - hist[-1 - int(per_unit)]) < 0.01 * cd, (hist[-1 - int(per_unit)], cd)
    ref = schiller_naumann(re)
    assert abs(cd / ref - 1.0) < TOL, (re, cd, ref)
    return cd / ref


@pytest.mark.slow
def test_drag_re10():
    """Re = 10 is the calibration point of r_d (module docstring), so it is not a validation:
    slow tier only. CI validates at Re = 50, which did not enter the calibration."""
    hist, per, wall = sphere_drag(10.0, t_end=5.0)
    ratio = _check(10.0, hist, per)
    print(f"Re = 10: C_D = {hist[-1]:.4f}, SN {schiller_naumann(10.0):.4f}, ratio {ratio:.4f}, "
          f"{wall:.1f} s")


@pytest.mark.slow
def test_drag_re1():
    hist, per, wall = sphere_drag(1.0, t_end=3.0)
    ratio = _check(1.0, hist, per)
    print(f"Re = 1: C_D = {hist[-1]:.4f}, ratio {ratio:.4f}, {wall:.1f} s")


@pytest.mark.slow
def test_confinement_re10():
    """The 8 D box against an 11.2 D box: under 2% apart (measured 0.7%)."""
    narrow = sphere_drag(10.0, t_end=5.0)[0][-1]
    wide = sphere_drag(10.0, cells=(56, 56, 56), t_end=5.0)[0][-1]
    assert abs(narrow / wide - 1.0) < 0.02, (narrow, wide)


# Re = 50 at D/h = 5 (40 x 40 x 64 cells, 8 D/U): in CI through
# tests/validation/test_accuracy_quick.py::test_ib_drag_within_issue_bound, which runs this very
# case (case.run with case.box_cells(5, 8, 12.8), t_end 8) and asserts what _check and
# sphere_drag do here (within 10% of Schiller-Naumann, steady over the last D/U, slip < 5% U);
# one run serves both (it was run twice, ~55 s each on CI's 2 cores). By hand:
# `python -m benchmarks.accuracy --quick --cases ib_drag --no-f32`.


# ---------------------------------------------------------------- D/h = 10 (slow)
# The same box at twice the resolution: 80 x 80 x 112 cells (Re = 50: 80 x 80 x 128), r_d = 0.5,
# t_end as above; within 5% of Schiller-Naumann after a confinement correction the test
# measures itself.
# Confinement. The test box is confined twice: by the side walls (8 D) and by the inflow plate
# 4 D upstream of the sphere (uniform w, no tangential slip). Both raise C_D. The factor
#     f = C(16 D wide, plate 8 D upstream) / C(8 D wide, plate 4 D upstream)
# is measured at D/h = 4 (the same length behind the sphere; steady at t = 10 D/U; Re = 50
# keeps a ~0.5% oscillation, so both are the mean over t = 10-20 D/U) and applied at D/h = 10
# (assumed independent of D/h: the D/h = 5 width study of the module docstring gave the same
# +4% and +1.1% as D/h = 4). Width and plate studies apart (benchmarks/results/ib_drag/
# ib_drag_confinement_*; `python -m benchmarks.ib_drag_accuracy --help`):
# Re = 1: the walls +4.2% over the width-extrapolated value, the plate +3.2%; Re = 10: +1.0% and
# +1.8%; Re = 50: about +0.4% and +1.6%. The 16 D box is itself slightly confined (the fits put
# it within about 0.6% of unbounded at Re = 1), so the corrected C_D is still an upper bound.
# The downstream length does not matter (+2 D behind the sphere: +0.01% at Re = 1).
TOL_DH10 = 0.05
CONF_T_END = {1.0: 10.0, 10.0: 10.0, 50.0: 20.0}


def confinement_factor(re):
    """f = C(16 D, plate 8 D) / C(8 D, plate 4 D) at D/h = 4 (the comment above)."""
    t_end = CONF_T_END[re]
    length = case.LENGTH[re]
    narrow = case.run(re, cells=case.box_cells(4.0, length=length), t_end=t_end, dh=4.0)
    wide = case.run(re, cells=case.box_cells(4.0, width=16.0, length=length + 4.0), t_end=t_end,
                    z_c=8.0, dh=4.0)

    def value(r):
        if t_end < 16.0:
            return r["cd"]
        return float(sum(r["hist"][len(r["hist"]) // 2:]) / (len(r["hist"]) - len(r["hist"]) // 2))

    f = value(wide) / value(narrow)
    print(f"Re = {re:g}: confinement factor {f:.4f} = {value(wide):.4f} / {value(narrow):.4f} "
          f"({narrow['wall_s'] + wide['wall_s']:.0f} s)")
    assert f < 1.0  # both confinements raise C_D
    return f


@pytest.mark.slow
@pytest.mark.parametrize("re", [1.0, 10.0, 50.0])
def test_drag_dh10(re):
    """D/h = 10 in the 8 D box: C_D (confinement-corrected) within 5% of Schiller-Naumann."""
    factor = confinement_factor(re)
    cells = case.box_cells(10.0, length=case.LENGTH[re])
    hist, per, wall = sphere_drag(re, cells=cells, t_end=case.T_END[re], dh=10.0)
    cd = hist[-1]
    # steady: under 1% change over the last D/U
    assert abs(cd - hist[-1 - int(per)]) < 0.01 * cd, (hist[-1 - int(per)], cd)
    ref = schiller_naumann(re)
    corrected = cd * factor
    print(f"Re = {re:g}, D/h = 10: C_D = {cd:.4f} (ratio {cd / ref:.4f}), confinement-corrected "
          f"{corrected:.4f} (ratio {corrected / ref:.4f}), {wall:.1f} s")
    assert abs(corrected / ref - 1.0) < TOL_DH10, (re, cd, corrected, ref)
