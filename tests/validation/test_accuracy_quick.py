"""Convergence of the reference cases (dpib_taichi.validation) at the order each method promises.

The quick settings of the accuracy report (benchmarks/accuracy.py --quick tabulates the same
cases at these settings, and more in full mode). Observed order: the least-squares slope of
log(error) against log(knob) over all the settings (dpib_taichi.validation.observed_order),
positive when the error falls with refinement. Tolerances on the order come from what each
method promises (its module docstring and validation test), not from the measured values;
each test names its reference and its tolerance. The f64 cases run in this process (the
session's Taichi, sharing the DEM kernels of model.build(reuse=True)); the f32 comparison runs
in a child process (Taichi's precision is fixed per process).

Measured (2-core CPU, f64): binary collision e_n 1.91 / 1.94, t_c 2.01 / 2.00 (bead-bead /
bead-wall); Poisson 2.01 (max), 2.03 (RMS); channel 2.00; Ergun -0.76% / -2.12% (layer mean,
3 / 2 mm), -3.25% / -2.21% (core); IB drag at Re = 50 +7.78% / +4.65% (D/h 4 / 5).
"""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from dpib_taichi.validation import (
    channel,
    collision,
    ergun,
    ib_drag,
    observed_order,
    poisson,
)
from tests.support import ROOT, child_env

STEPS_PER_TC = [10, 20, 50, 100, 200]
POISSON_N = [8, 16, 32]
CHANNEL_N = [4, 8, 16]
IB_RE = 50.0


@pytest.fixture(scope="module")
def collisions():
    """{(wall, what): [error at each of STEPS_PER_TC]}, what "e_n" or "t_c"."""
    out = {}
    for wall in (False, True):
        rows = [collision.errors(collision.collide(n, wall)) for n in STEPS_PER_TC]
        out[wall, "e_n"] = [r[0] for r in rows]
        out[wall, "t_c"] = [r[1] for r in rows]
    return out


@pytest.fixture(scope="module")
def poisson_rows():
    from dpib_taichi import backend
    return [poisson.solve(n, "mgpcg", 1e-10, backend.np_real(), max_iter=100) for n in POISSON_N]


ROUNDOFF_COLUMN = (8, 8, 32)
F32_CHILD = f"ROUNDOFF_COLUMN = {ROUNDOFF_COLUMN}" + """
import json, sys
import numpy as np
from dpib_taichi import backend
backend.init(sys.argv[1], "f32")
from dpib_taichi.validation import collision, poisson
out = {}
for wall in (False, True):
    e_n, t_c = collision.errors(collision.collide(10, wall, precision="f32"))
    out[f"e_n,{wall}"], out[f"t_c,{wall}"] = e_n, t_c
r = poisson.solve(8, "mgpcg", 1e-4, np.float32, max_iter=100)
out["max error"], out["RMS error"] = r["max_error"], r["rms_error"]
from dpib_taichi.scene.numerics import f32_min_tolerance
for method in ("mgpcg", "cg"):
    for path, serial_below in (("one launch", None), ("per kernel", 1)):
        out[f"roundoff,{method},{path}"] = poisson.roundoff_column(
            ROUNDOFF_COLUMN, method, f32_min_tolerance(ROUNDOFF_COLUMN), np.float32, serial_below)
print("RESULT " + json.dumps(out))
"""


@pytest.fixture(scope="module")
def f32_coarsest():
    """The coarsest settings in f32 (a child process): binary collisions at t_c/10, Poisson at 8^3
    (MGPCG to 1e-4: the f32 residual cannot go far below n^2 x 2e-8)."""
    env = child_env()
    proc = subprocess.run([sys.executable, "-c", F32_CHILD, os.environ.get("DPIB_TEST_ARCH", "cpu")],
                          capture_output=True, text=True, env=env, cwd=ROOT, timeout=1800, check=False)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")][-1]
    return json.loads(line[len("RESULT "):])


@pytest.mark.parametrize("wall", [False, True], ids=["bead-bead", "bead-wall"])
@pytest.mark.parametrize("what", ["e_n", "t_c"])
def test_binary_collision_second_order(collisions, wall, what):
    """Reference: the analytic linear spring-dashpot (restitution exactly e_n = 0.97, duration
    t_c = pi / sqrt(k_n/m_eff - (eta_n/2 m_eff)^2)); Table-1 glass, head on at 0.1 m/s. The
    scheme is second order in dt (dpib_taichi/physics/dem/laws.py: predicted dashpot velocity,
    contact window integrated exactly). Asserted over dt = t_c/10, /20, /50, /100, /200:
    observed order >= 1.8 (2 - 0.2, as tests/validation/test_dem_collisions.py), and the error
    at t_c/200 below the one at t_c/10 by at least 200x (second order would give 400x)."""
    errs = collisions[wall, what]
    order = observed_order(STEPS_PER_TC, errs, "up")
    print(f"{what}, wall={wall}: errors {errs}, order {order:.3f}")
    assert not any(np.isnan(errs))
    assert order >= 1.8, (what, wall, order, errs)
    assert errs[0] / errs[-1] >= 200, errs


@pytest.mark.parametrize("key", ["max_error", "rms_error"])
def test_poisson_second_order(poisson_rows, key):
    """Reference: the manufactured solution of dpib_taichi.validation.poisson (variable a,
    Neumann on five faces, Dirichlet top). 7-point finite volumes are second order
    (tests/validation/test_poisson.py); MGPCG to relative residual 1e-10, far below the
    discretisation error. Asserted over 8^3, 16^3, 32^3: observed order within 2 +- 0.3."""
    errs = [r[key] for r in poisson_rows]
    order = observed_order(POISSON_N, errs, "up")
    print(f"Poisson {key}: {errs}, order {order:.3f}")
    assert abs(order - 2.0) <= 0.3, order


def test_channel_second_order():
    """Reference: the plane Poiseuille parabola (dpib_taichi.validation.channel). The error is
    the ghost-value no-slip wall, max error / v_max = (h/L)^2: second order
    (tests/validation/test_flow.py). Asserted over n = 4, 8, 16: observed order within 2 +- 0.3,
    and at steady state (last-step change < 1e-6 v_max on every grid)."""
    rows = [channel.run(n, "mgpcg", 1e-10) for n in CHANNEL_N]
    errs = [r["max_error"] for r in rows]
    order = observed_order(CHANNEL_N, errs, "up")
    print(f"channel: {errs}, order {order:.3f}")
    assert abs(order - 2.0) <= 0.3, order
    assert all(r["last_change"] < 1e-6 for r in rows)


def test_ergun_bounded_and_tolerance_free():
    """Reference: Ergun (1952) at the measured eps. No convergence order is promised (the model
    reproduces Ergun exactly only for a uniform eps; the lattice fill and its wall gap are
    sampled differently by each grid), so what is asserted is the issue-3 bound: |error| < 5%
    for the layer mean and the core columns on the 3 mm and 2 mm grids (U = 0.1 m/s, 4 ms).
    The pressure solve is for the increment p', which vanishes at steady state, so dP/L must not
    depend on the tolerance (1e-4 against 1e-8 on the 2 mm grid): relative difference below
    1e-3, the runs' own steadiness criterion (dP/L within 1e-3 of its final value)."""
    U, end = 0.10, 0.004
    for hmm in (3.0, 2.0):
        cells = [round(L / (hmm * 1e-3)) for L in ergun.BOX]
        runs = {tol: ergun.run(cells, U, tol, "mgpcg", end) for tol in ((1e-4, 1e-8) if hmm == 2.0 else (1e-8,))}
        tight = runs[1e-8]
        print(f"h = {hmm} mm: layer mean {tight['rel_error']:+.3%}, core {tight['rel_error_core']:+.3%}")
        assert abs(tight["rel_error"]) < 0.05, tight
        assert abs(tight["rel_error_core"]) < 0.05, tight
        if hmm == 2.0:
            d = [r["dPdL"] for r in runs.values()]
            print(f"dP/L at tol 1e-4, 1e-8: {d}, errors {[r['rel_error'] for r in runs.values()]}")
            assert abs(runs[1e-4]["rel_error"]) < 0.05, runs[1e-4]
            assert max(d) / min(d) - 1 < 1e-3, d


def test_ib_drag_within_issue_bound():
    """Reference: Schiller-Naumann, C_D = (24/Re)(1 + 0.15 Re^0.687) = 1.538 at Re = 50; the
    fixed sphere of dpib_taichi.validation.ib_drag in an 8 D x 8 D x 12.8 D box, r_d = 0.5,
    8 D/U from uniform flow. No order is promised (the retraction is calibrated; the signed
    error can change sign along D/h), so what is asserted is the sphere-drag criterion at its
    resolution, |C_D/C_SN - 1| < 10% at D/h = 5, and that the error at D/h = 5 is below the one
    at D/h = 4 (measured +7.78% at D/h 4, +4.65% at D/h 5).

    The D/h = 5 run is tests/validation/test_ib_sphere_drag.py's Re = 50 case (40 x 40 x 64
    cells, 8 D/U), run once for both: its checks are here too: steady (C_D changed under 1%
    over the last D/U; measured -0.12%) and no-slip held after the projection (slip below 5%
    of U; measured 3.8%)."""
    ref = ib_drag.schiller_naumann(IB_RE)
    runs = {}
    for dh in (4.0, 5.0):
        cells = ib_drag.box_cells(dh, width=ib_drag.WIDTH, length=ib_drag.LENGTH[IB_RE])
        runs[dh] = ib_drag.run(IB_RE, cells=cells, t_end=ib_drag.T_END[IB_RE], dh=dh, rd=ib_drag.RD)
    err = {dh: abs(r["cd"] / ref - 1.0) for dh, r in runs.items()}
    print(f"ib_drag: C_D {[(dh, round(r['cd'], 4)) for dh, r in runs.items()]}, SN {ref:.4f}, errors "
          f"{[format(r['cd'] / ref - 1.0, '+.2%') for r in runs.values()]}; D/h 5: drift {runs[5.0]['drift']:+.2%}, "
          f"slip {runs[5.0]['slip'] / ib_drag.U:.1%} of U")
    assert err[5.0] < 0.10, err
    assert err[5.0] < err[4.0], err
    assert abs(runs[5.0]["drift"]) < 0.01, runs[5.0]["drift"]
    assert runs[5.0]["slip"] < 0.05 * ib_drag.U, runs[5.0]["slip"]


@pytest.mark.parametrize("label", ["e_n,False", "t_c,False", "e_n,True", "t_c,True", "max error", "RMS error"])
def test_f32_matches_f64_where_discretisation_dominates(collisions, poisson_rows, f32_coarsest, label):
    """f32 against f64 (time.precision; f32 in a child process). Reference: the f64 run of the
    same setting. At the coarsest setting the discretisation error (>= 5e-4 relative for the
    binary collision at t_c/10, 3.5e-2 for Poisson at 8^3) is far above the f32 rounding
    (~1e-4 of the overlap for the beads 2 mm from the origin; f32 MGPCG residual floor ~1e-6 at
    8^3), so the two errors must agree to 10%. Finer f32 settings are not asserted: their errors
    level off at the rounding floor."""
    if label in ("max error", "RMS error"):
        e64 = poisson_rows[0]["max_error" if label == "max error" else "rms_error"]
    else:
        what, wall = label.split(",")
        e64 = collisions[wall == "True", what][0]
    e32 = f32_coarsest[label]
    print(f"{label}: coarsest f64 {e64:.4e}, f32 {e32:.4e}")
    assert abs(e32 / e64 - 1.0) <= 0.1, (label, e64, e32)


@pytest.mark.parametrize("method", ["mgpcg", "cg"])
@pytest.mark.parametrize("path", ["one launch", "per kernel"])
def test_f32_pressure_stops_at_roundoff(f32_coarsest, method, path):
    """The round-off stop (pressure/solver.py) in f32, on both solve paths: div grad p = 1 in
    an 8 x 8 x 32 column (validation.poisson.roundoff_column), to the loader's f32 tolerance
    max(1e-5, 2e-8 n^2) = 2.0e-5. The uniform rhs is the lowest mode, where the f32 residual
    stalls near 1e-4 (without the stop: SolverNotConverged after max_iter). Reference: the
    discrete solution by a direct f64 solve. Asserted: the case does stall above tol (else the
    test shows nothing), the solve ends at the round-off stop within 100 iterations, and the
    forward error is within what the stop's backward error allows, 2 kappa * 8 eps (kappa: the
    operator's condition number, 1.7e3; measured errors are ~3e-6, that bound 1.6e-3)."""
    r = f32_coarsest[f"roundoff,{method},{path}"]
    print(r)
    assert r["rel_residual"] > 2.0e-5, r
    assert r["at_roundoff"] and r["iterations"] <= 100, r
    assert r["forward_error"] <= 2.0 * r["kappa"] * 8.0 * r["eps"], r


def test_f64_pressure_never_meets_roundoff_stop():
    """The same column in f64 to 1e-8: the round-off stop must not fire (its backward error
    would need ||L|| ||p|| / ||b|| > 5e6; here ~2.4e3), and the solution is the direct solve's
    to the residual's bound (kappa * 1e-8 = 1.7e-5, with the factor 2 of the first-order bound)."""
    from dpib_taichi import backend
    r = poisson.roundoff_column(ROUNDOFF_COLUMN, "mgpcg", 1e-8, backend.np_real())
    print(r)
    assert not r["at_roundoff"] and r["rel_residual"] <= 1e-8, r
    assert r["forward_error"] <= 2.0 * r["kappa"] * 1e-8, r
