"""The accuracy report in quick mode (benchmarks/accuracy.py --quick): every case's error falls
with refinement at the order its method promises.

The f64 cases run in this process (the session's Taichi, sharing the DEM kernels that
tests/dem_helpers.py caches); the f32 cases run in a child process (Taichi's precision is
fixed per process), only the cases with cheap compiles in quick mode (binary collision,
Poisson). Observed order: the least-squares slope of log(error) against log(knob) over all
the quick settings (accuracy.fitted_order), positive when the error falls with refinement.
Tolerances on the order come from what each method promises (its docstring and validation
test), not from the measured values; each test names its reference and its tolerance.
Measured (2-core CPU, f64): binary collision e_n 1.91 / 1.94, t_c 2.01 / 2.00 (bead-bead /
bead-wall); Poisson 2.01 (max), 2.03 (RMS); channel 2.00; Ergun -0.80% / -2.17% (layer mean,
3 / 2 mm), -3.25% / -2.22% (core); IB drag at Re = 50 +12.9% / +8.9% (D/h 4 / 5). Time (the f64
cases, IB drag included, 2026-12-17 on a 2-core machine): 181 s with Taichi's offline cache warm,
190 s from a cold one (it is stepping, not compiling; the 20 s warm and 87 s cold written here
before no longer hold). The full-mode-only cases (ten_cate, crater) are
skipped in quick mode.
"""
import importlib.util
import math
import os
import sys

import pytest

from ib_drag_case import U as IB_U  # tests/ib_drag_case.py: the fixed-sphere set-up (inflow speed, m/s)

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))


def _load():
    spec = importlib.util.spec_from_file_location("accuracy_report", os.path.join(ROOT, "benchmarks", "accuracy.py"))
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


acc = _load()


@pytest.fixture(scope="module")
def f64():
    from dpib_taichi import backend
    return acc.run_cases(quick=True, precision=backend.precision() or "f64")


@pytest.fixture(scope="module")
def f32():
    return acc.run_subprocess("f32", quick=True, names=acc.f32_names(True),
                              arch=os.environ.get("DPIB_TEST_ARCH", "cpu"))


def _series(res, case, label_start):
    out = [s for s in res["cases"][case] if s["label"].startswith(label_start)]
    assert out, (case, label_start, [s["label"] for s in res["cases"][case]])
    return out


@pytest.mark.parametrize("label", ["e_n, bead-bead", "t_c, bead-bead", "e_n, bead-wall", "t_c, bead-wall"])
def test_binary_collision_second_order(f64, label):
    """Reference: the analytic linear spring-dashpot (restitution exactly e_n = 0.97, duration
    t_c = pi / sqrt(k_n/m_eff - (eta_n/2 m_eff)^2)); Table-1 glass, head on at 0.1 m/s. The
    scheme is second order in dt (dpib_taichi/physics/dem/laws.py: predicted dashpot velocity,
    contact window integrated exactly). Asserted over dt = t_c/10, /20, /50, /100, /200:
    observed order >= 1.8 (2 - 0.2, as tests/validation/test_dem_collisions.py), and the error
    at t_c/200 below the one at t_c/10 by at least 200x (second order would give 400x)."""
    (s,) = _series(f64, "binary_collision", label)
    order = acc.fitted_order(s)
    errs = [r["error"] for r in s["rows"]]
    print(f"{label}: errors {errs}, order {order:.3f}")
    assert order >= 1.8, (label, order, errs)
    assert errs[0] / errs[-1] >= 200, errs


@pytest.mark.parametrize("label", ["max error", "RMS error"])
def test_poisson_second_order(f64, label):
    """Reference: the manufactured solution of benchmarks/poisson_accuracy.py (variable a,
    Neumann on five faces, Dirichlet top). 7-point finite volumes are second order
    (tests/validation/test_poisson.py); MGPCG to relative residual 1e-10, far below the
    discretisation error. Asserted over 8^3, 16^3, 32^3: observed order within 2 +- 0.3."""
    (s,) = _series(f64, "poisson", label)
    order = acc.fitted_order(s)
    print(f"Poisson {label}: {[r['error'] for r in s['rows']]}, order {order:.3f}")
    assert abs(order - 2.0) <= 0.3, order


def test_channel_second_order(f64):
    """Reference: the plane Poiseuille parabola (benchmarks/flow_accuracy.py set-up). The error
    is the ghost-value no-slip wall, max error / v_max = (h/L)^2: second order
    (tests/validation/test_flow.py). Asserted over n = 4, 8, 16: observed order within 2 +- 0.3,
    and at steady state (last-step change < 1e-6 v_max on every grid)."""
    (s,) = _series(f64, "channel", "max error")
    order = acc.fitted_order(s)
    print(f"channel: {[r['error'] for r in s['rows']]}, order {order:.3f}")
    assert abs(order - 2.0) <= 0.3, order
    assert all(r["last_change"] < 1e-6 for r in s["rows"])


def test_ergun_bounded_and_tolerance_free(f64):
    """Reference: Ergun (1952) at the measured eps. No convergence order is promised (the model
    reproduces Ergun exactly only for a uniform eps; the lattice fill and its wall gap are
    sampled differently by each grid), so what is asserted is the issue-3 bound: |error| < 5%
    for the layer mean and the core columns on the 3 mm and 2 mm grids. The pressure solve is
    for the increment p', which vanishes at steady state, so dP/L must not depend on the
    tolerance (1e-4 against 1e-8): relative difference below 1e-3, the runs' own steadiness
    criterion (dP/L within 1e-3 of its final value)."""
    for s in _series(f64, "ergun", ""):
        for r in s["rows"]:
            assert r["error"] < 0.05, (s["label"], r)
    tol_series = [s for s in f64["cases"]["ergun"] if s["label"].endswith("vs tol")]
    assert tol_series
    for s in tol_series:
        d = [r["dPdL"] for r in s["rows"]]
        print(f"{s['label']}: dP/L {d}, errors {[r['signed_error'] for r in s['rows']]}")
        assert len(d) >= 2 and max(d) / min(d) - 1 < 1e-3, d


def test_ib_drag_within_issue_bound(f64):
    """Reference: Schiller-Naumann, C_D = (24/Re)(1 + 0.15 Re^0.687) = 1.538 at Re = 50; the
    fixed sphere of tests/ib_drag_case.py in an 8 D x 8 D x 12.8 D box, r_d = 0.5, 8 D/U from
    uniform flow. No order is promised (the retraction is calibrated; the signed error can
    change sign along D/h), so what is asserted is issue 4's criterion at its resolution,
    |C_D/C_SN - 1| < 10% at D/h = 5, and that the error at D/h = 5 is below the one at D/h = 4
    (measured +12.9% at D/h 4, +8.9% at D/h 5).

    The D/h = 5 run is tests/validation/test_ib_sphere_drag.py's Re = 50 case (40 x 40 x 64
    cells, 8 D/U), run once for both: its checks are here too, as they were there: steady
    (C_D changed under 1% over the last D/U; measured -0.12%) and no-slip held after the
    projection (slip below 5% of U; measured 3.9%)."""
    (s,) = _series(f64, "ib_drag", "|C_D/C_SN - 1|, Re = 50")
    err = {r["setting"]: r["error"] for r in s["rows"]}
    print(f"ib_drag: signed errors {[(r['setting'], r['signed_error']) for r in s['rows']]}")
    assert sorted(err) == [4.0, 5.0], err
    assert err[5.0] < 0.10, err
    assert err[5.0] < err[4.0], err
    (r5,) = [r for r in s["rows"] if r["setting"] == 5.0]
    assert abs(r5["drift_last_DU"]) < 0.01, r5
    assert r5["slip"] < 0.05 * IB_U, r5


def test_full_only_cases_skipped(f64):
    """ten_cate and crater (minutes per run) are full mode only: quick mode returns no series."""
    for name, case in acc.CASES.items():
        assert (name in f64["cases"]) == (not case.full_only), name
    assert acc.CASES["ten_cate"].full_only and acc.CASES["crater"].full_only
    assert not set(acc.f32_names(True)) & {"ib_drag", "ten_cate", "crater"}


@pytest.mark.parametrize("case", ["binary_collision", "poisson"])
def test_f32_matches_f64_where_discretisation_dominates(f64, f32, case):
    """f32 against f64 (time.precision; f32 in a child process). Reference: the f64 run of the
    same settings. At the coarsest setting the discretisation error (>= 5e-4 relative for the
    binary collision at t_c/10, 3.5e-2 for Poisson at 8^3) is far above the f32 rounding
    (~1e-4 of the overlap for the beads 2 mm from the origin; f32 MGPCG residual floor ~1e-6 at
    8^3), so the two errors must agree to 10%. The finer f32 settings are reported, not
    asserted: their errors level off at the rounding floor (see benchmarks/RESULTS.md)."""
    for s64, s32 in zip(f64["cases"][case], f32["cases"][case]):
        assert s64["label"] == s32["label"]
        e64, e32 = s64["rows"][0]["error"], s32["rows"][0]["error"]
        print(f"{case} {s64['label']}: coarsest f64 {e64:.4e}, f32 {e32:.4e}")
        assert abs(e32 / e64 - 1.0) <= 0.1, (s64["label"], e64, e32)


def test_report_files(f64, f32, tmp_path):
    """The writer makes report_<case>.{csv,md,png} for every case and replaces only its own
    section of a markdown file (a copy of benchmarks/RESULTS.md here)."""
    results = [acc.json.loads(acc.json.dumps(acc._jsonable(f64))), f32]
    for name in f64["cases"]:
        acc.write_case(name, results, str(tmp_path))
        for ext in ("csv", "md", "png"):
            assert (tmp_path / f"report_{name}.{ext}").stat().st_size > 0
    md = tmp_path / "RESULTS.md"
    src = os.path.join(ROOT, "benchmarks", "RESULTS.md")
    before = open(src).read() if os.path.exists(src) else "# Benchmark results\n"
    md.write_text(before)
    acc.replace_section(str(md), acc.SECTION, acc.summary_markdown(results, True, ["--quick"], 1.0,
                                                                     str(tmp_path)))
    acc.replace_section(str(md), acc.SECTION, "replaced\n")
    text = md.read_text()
    assert text.count(f"## {acc.SECTION}") == 1 and "replaced" in text
    others = [ln for ln in before.splitlines() if ln.startswith("## ") and ln != f"## {acc.SECTION}"]
    for ln in others:
        assert ln in text
    assert not any(math.isnan(r["error"]) for s in f64["cases"]["binary_collision"] for r in s["rows"])
