"""Minimum fluidization, on a bed of its own: 0.5 mm glass in a box periodic in x and y
(6.4 x 6.4 mm, 12.8 d; 4 x 4 cells), about 8.6 mm deep, prepared the same way, then the inflow
ramps from 0 to 0.35 m/s. Reference: once fluidized, the pressure drop across the bed carries
the beads' buoyant weight, dP - rho_g g L_z = sum V_p (rho_p - rho_g) g / A (momentum balance of
the whole column; no side walls, so no wall shear), within 5%; and the superficial velocity
where it levels off (the fixed-bed branch, fitted as a U + b U^2 below 60% of the plateau,
meets the plateau: the construction of Kunii & Levenspiel 1991, ch. 3) within 15% of the Wen &
Yu (1966) correlation Re_mf = sqrt(33.7^2 + 0.0408 Ar) - 33.7, U_mf = 0.188 m/s for 0.5 mm
glass in air. Measured: level-off +3.1%, U_mf 0.2012 m/s = +6.6% of Wen-Yu (18% above
Ergun's U_mf at the bed's mean solid fraction 0.627; see the test's comments).
Scene: scenes/bed_small.toml with the overrides below.
"""
import os

import h5py
import numpy as np

from dpib_taichi import cli
from dpib_taichi.scene import toml_text
from tests.support import ROOT

SCENE = os.path.join(ROOT, "scenes", "bed_small.toml")


RHO_G, MU_G, G = 1.2, 1.8e-5, 9.81
# The U_mf bed: 0.5 mm glass (sigma 0.02 mm), 3,363 beads in a 6.4 x 6.4 mm box periodic in x and
# y (4 x 4 cells of 1.6 mm = 3.2 d), a bed about 8.6 mm deep, prepared as dpib prepare does
# (poured through an upflow of 0.4 m/s, about 2 U_mf, kept fluidized, ramped down to zero,
# settled: interior solid fraction 0.631), then 0 -> 0.35 m/s in 0.15 s (2.3 m/s^2; the gas
# relaxes in about 4e-5 s). 10 DEM steps per collision (neither the fixed-bed pressure drop nor
# the weight depends on the collision resolution; halves the cost).
# Why periodic: with side walls the loose bead layers along them carry the gas around the core
# (at cells of 3 d a whole ring of wall cells sees the looser packing: in the 6 mm box they
# passed the gas at 52% of Ergun's interior resistance), so U_mf came out +54% of Wen-Yu in a
# 6 mm box (12 d), +22.5% at 18 d and
# +20.6% at 24 d (12 x 12 mm, 11,824 beads, frictionless walls, free-slip gas walls; level-off
# +3.1%): the wall layers' share of the cross-section falls only as 1/width. The periodic box
# has none (measured here: +6.6%, level-off +3.1%; +6.8% and +3.0% in another run: float-atomic
# summation order).
# Not a reference, reported: the fixed-bed branch lies 13% below Ergun at the bed's mean solid
# fraction (dP/W 0.110 against Ergun's 0.126 at U = 0.023 m/s), so U_mf is 18% above Ergun's
# there (0.1703 m/s); the model's drag is Ergun's on a uniform (lattice) bed within 5%
# (test_fixed_bed.py), so the gap comes with the random packing; a likely cause, not separated
# yet, is the cell-to-cell voidage scatter at 3 d cells (Ergun's resistance is convex in the
# solid fraction, so the gas takes the looser cells).
BOX_UMF = [0.0064, 0.0064, 0.027]
CELLS_UMF = [4, 4, 18]
U_PREP, U_END, T_RAMP = 0.4, 0.35, 0.15


def wen_yu_umf(d, rho_p, rho_g=RHO_G, mu=MU_G, g=G):
    """Wen & Yu (1966): Re_mf = sqrt(33.7^2 + 0.0408 Ar) - 33.7, Ar = d^3 rho_g (rho_p - rho_g) g / mu^2."""
    ar = d ** 3 * rho_g * (rho_p - rho_g) * g / mu ** 2
    return (np.sqrt(33.7 ** 2 + 0.0408 * ar) - 33.7) * mu / (rho_g * d)


def ergun_umf(d, eps, rho_p, rho_g=RHO_G, mu=MU_G, g=G):
    """U where Ergun's dP/L equals the buoyant bed weight per volume (1 - eps)(rho_p - rho_g) g."""
    a = 150.0 * mu * (1.0 - eps) ** 2 / (eps ** 3 * d ** 2)
    b = 1.75 * rho_g * (1.0 - eps) / (eps ** 3 * d)
    w = (1.0 - eps) * (rho_p - rho_g) * g
    return (-a + np.sqrt(a * a + 4.0 * b * w)) / (2.0 * b)


def test_minimum_fluidization_ramp(tmp_path):
    """dP levels off at the bed's buoyant weight per area (5%), at a U_mf within 15% of Wen-Yu."""
    assert abs(wen_yu_umf(5e-4, 2500.0) - 0.188) < 1e-3  # the issue's figure (0.1885)
    data = toml_text.loads(open(SCENE).read())
    data["name"] = "umf_bed"
    data["domain"]["size"] = BOX_UMF
    data["particles"] = {"diameter": 5e-4, "diameter_std": 2e-5, "density": 2500.0,
                         "fill_height": 0.009, "seed": 5}
    data["domain"]["periodic"] = ["x", "y"]
    data["domain"].pop("walls", None)  # the default: the floor only, once x and y wrap
    data["fluid"]["cells"] = CELLS_UMF
    data["fluid"]["inflow_velocity"] = [[0.0, U_PREP], [0.1, U_PREP], [0.3, 0.0]]
    # the precision of the test process (tests/conftest.py: DPIB_TEST_PRECISION); cli.main starts
    # Taichi at the scene's
    precision = os.environ.get("DPIB_TEST_PRECISION", "f64")
    data["time"] = {"end": 0.35, "dem_steps_per_collision": 10, "precision": precision}
    prep = tmp_path / "umf_bed.toml"
    prep.write_text(toml_text.dumps(data))
    assert cli.main(["prepare", str(prep), "--out", str(tmp_path / "bed"), "--quiet"]) == 0
    bed = tmp_path / "bed" / "bed.h5"
    with h5py.File(bed, "r") as f:
        r = np.asarray(f["snapshots/000000/particles/radius"])
        v = np.asarray(f["snapshots/000000/particles/velocity"])
        height = float(f.attrs["bed_height"])
        phi_interior = float(f.attrs["solid_fraction"])
    lx, ly, lz = BOX_UMF
    volume = np.sum(4.0 / 3.0 * np.pi * r ** 3)
    phi = volume / (lx * ly * height)
    ref = wen_yu_umf(2.0 * r.mean(), 2500.0)
    assert np.sqrt(np.mean(np.sum(v ** 2, axis=1))) < 0.01 * ref  # at rest (1% of the gas speed)

    data["name"] = "umf_ramp"
    data["particles"] = {"density": 2500.0, "from": str(bed)}
    data["fluid"]["cells"] = [4, 4, 17]  # >= 3 d of the prepared bed's sampled mean diameter
    data["fluid"]["inflow_velocity"] = [[0.0, 0.0], [T_RAMP, U_END]]
    data["time"] = {"end": T_RAMP, "dem_steps_per_collision": 10, "precision": precision}
    data["output"] = {"series_interval": 0.001, "snapshot_interval": T_RAMP}
    scene = tmp_path / "umf.toml"
    scene.write_text(toml_text.dumps(data))
    out = tmp_path / "run"
    assert cli.main(["run", str(scene), "--out", str(out), "--quiet"]) == 0
    with h5py.File(out / "run.h5", "r") as f:
        assert f.attrs["status"] == "finished"
        t = np.asarray(f["series/time"])
        dp = np.asarray(f["series/pressure_drop"])
        wall = float(f.attrs["wall_seconds"])
    weight = volume * (2500.0 - RHO_G) * G / (lx * ly)
    res = umf_analysis(t, dp - RHO_G * G * lz, np.interp(t, [0.0, T_RAMP], [0.0, U_END]))
    u_ergun = ergun_umf(2.0 * r.mean(), 1.0 - phi, 2500.0)
    print(f"{len(r)} beads, bed {1e3 * height:.2f} mm, mean solid fraction {phi:.4f} (interior {phi_interior:.4f}); "
          f"weight {weight:.2f} Pa, level-off {res['level']:.2f} Pa ({res['level'] / weight - 1:+.2%}) at U = "
          f"{res['u_level']:.4f} m/s; U_mf {res['u_mf']:.4f} m/s: Wen-Yu {ref:.4f} ({res['u_mf'] / ref - 1:+.2%}), "
          f"Ergun at the mean voidage {u_ergun:.4f} ({res['u_mf'] / u_ergun - 1:+.2%}); "
          f"{res['n_fixed']} fixed-bed points; ramp {wall:.0f} s stepping")
    for ui, pi in zip(res["U"][::8], res["dp"][::8]):
        print(f"  U = {ui:.3f} m/s  dP_bed / weight = {pi / weight:.4f}")
    assert res["n_fixed"] >= 20
    # the momentum balance of the column once the gas carries the bed
    assert abs(res["level"] / weight - 1.0) < 0.05
    # the superficial velocity where it does (Kunii & Levenspiel's construction) against Wen-Yu
    assert abs(res["u_mf"] / ref - 1.0) < 0.15


def umf_analysis(t, dp_bed, U):
    """Level-off value and U_mf of a ramp-up: dp_bed (Pa) against the superficial velocity U.
    The level-off value is the largest pressure drop of the ramp (the bed lifts there; in a box
    this narrow it then rises as a plug and the gas channels, and dP falls again); U_mf is where the fixed-bed branch,
    fitted as a U + b U^2 through the points below 60% of the level, reaches it."""
    level = float(np.max(dp_bed))
    fixed = (U > 0.0) & (dp_bed < 0.6 * level)
    a, b = np.linalg.lstsq(np.stack([U[fixed], U[fixed] ** 2], axis=1), dp_bed[fixed], rcond=None)[0]
    u_mf = float((-a + np.sqrt(a * a + 4.0 * b * level)) / (2.0 * b)) if b != 0.0 else level / a
    return dict(level=level, u_level=float(U[int(np.argmax(dp_bed))]), u_mf=u_mf, a=a, b=b,
                n_fixed=int(fixed.sum()), U=U, dp=dp_bed)
