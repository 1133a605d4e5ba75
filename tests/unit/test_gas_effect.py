"""The gas-effect analysis (dpib_taichi.analysis.gas_effect) on records with known answers.

References (the definitions of the module, evaluated by hand):
- a run against itself: |F_with| / |F_without| = 1 at every row, impulse ratio 1;
- a twin whose every force is half the run's: the ratio is 2 at every row, raw and smoothed
  (the smoothing is linear), impulse ratio 2;
- a gas force 5% of the contact force: the direct ratio's peak and impulse values are 5%;
- the depth at the stop: v(t) = -v0 (1 - t / T) crosses zero at t = T, where the bottom is
  v0 T / 2 below the surface.
Tolerances: 1e-12 (round-off), the depth 1e-9 m (the crossing is interpolated between rows
on an exactly linear v, so exact up to round-off).
"""
import math

import numpy as np
import pytest

from dpib_taichi.analysis import gas_effect as ge
from dpib_taichi.analysis.kinematics import RunData, run_kinematics

V0, T, R, MASS, SURFACE = 2.0, 0.04, 0.006, 2.26e-3, 0.036


def record(scale=1.0, gas_fraction=0.0, seed=1):
    """An intruder touching the surface at t = 0.001 s (a row) and decelerating linearly to
    rest at T after contact; a fluctuating contact force (seeded), the gas force a fraction of it."""
    n = 611
    t = np.arange(n) * 1e-4
    ts = t - 0.001
    v = np.where(ts < 0.0, -V0, -V0 * (1.0 - ts / T))
    z_bottom = np.where(ts < 0.0, -V0 * ts, -V0 * (ts - ts ** 2 / (2.0 * T)))
    pos = np.zeros((n, 3))
    pos[:, :2] = 0.024
    pos[:, 2] = SURFACE + R + z_bottom
    vel = np.zeros((n, 3))
    vel[:, 2] = v
    rng = np.random.default_rng(seed)
    fc = np.zeros((n, 3))
    fc[:, 2] = np.where(ts >= 0.0, MASS * (V0 / T + 9.81) * (1.0 + 0.5 * rng.random(n)), 0.0)
    fc[:, 0] = np.where(ts >= 0.0, 0.1 * fc[:, 2] * rng.standard_normal(n), 0.0)
    ff = gas_fraction * fc
    data = RunData(time=t, position=pos, velocity=vel, force_contact=scale * fc, force_fluid=scale * ff,
                   mass=MASS, radius=R, bed_surface=SURFACE)
    return ge.Run(data=data, k=run_kinematics(data))


def test_a_run_against_itself_is_one():
    a = record()
    tr = ge.total_ratio(a, a)
    assert np.allclose(tr["raw"], 1.0, rtol=0, atol=1e-12)
    assert np.allclose(tr["smooth"], 1.0, rtol=0, atol=1e-12)
    assert tr["median"] == pytest.approx(1.0, abs=1e-12) and tr["impulse"] == pytest.approx(1.0, abs=1e-12)


def test_a_twin_with_half_the_force_gives_two():
    a, b = record(), record(scale=0.5)
    tr = ge.total_ratio(a, b)
    ok = np.isfinite(tr["raw"])
    assert ok.sum() > 100
    assert np.allclose(tr["raw"][ok], 2.0, rtol=1e-12) and np.allclose(tr["smooth"][ok], 2.0, rtol=1e-12)
    assert tr["impulse"] == pytest.approx(2.0, rel=1e-12)
    assert tr["window_rows"] > 1  # the smoothing was applied (0.05 sqrt(D/g) = 1.2 ms = 11 rows here)


def test_direct_ratio_of_a_gas_force_five_percent_of_the_contact_force():
    d = ge.direct(record(gas_fraction=0.05))
    assert d["ratio_peak"] == pytest.approx(0.05, rel=1e-12)
    assert d["ratio_impulse"] == pytest.approx(0.05, rel=1e-12)


def test_depth_at_the_stop_and_the_table_row():
    a, b = record(gas_fraction=0.05), record()
    assert a.k.t_stop == pytest.approx(T, abs=1e-12)
    assert ge.stop_depth(a) == pytest.approx(V0 * T / 2.0, abs=1e-9)
    row = ge.pair_row(V0, a, b)
    assert row["depth_change"] == pytest.approx(0.0, abs=1e-12)
    assert row["t_stop_change"] == pytest.approx(0.0, abs=1e-12)
    assert row["ratio_impulse"] == pytest.approx(0.05, rel=1e-12)
    assert row["R_impulse"] > 1.0  # the gas force adds to the contact force here
    missing = ge.pair_row(V0, None, b)
    assert math.isnan(missing["ratio_peak"]) and math.isnan(missing["R_median"])


def test_figures_are_written(tmp_path):
    a, b = record(gas_fraction=0.05), record()
    rows = {"size": (2 * R, 9.81, [ge.pair_row(V0, a, b)])}
    paths = [ge.figure_direct({"size": {V0: a}}, tmp_path / "d.png"),
             ge.figure_total({"size": {V0: (a, b)}}, tmp_path / "t.png", control={"size": (b, b)}),
             ge.figure_stop_depth(rows, tmp_path / "s.png"), ge.figure_summary(rows, tmp_path / "u.png")]
    assert all(p.stat().st_size > 1000 for p in paths)


def test_drag_regime_on_a_uniform_snapshot(tmp_path):
    """Reference: a snapshot with uniform voidage 0.4, gas moving at U = 0.3 m/s upward through
    beads at rest, one bead per cell, a sphere in the middle: every near cell has slip U, so
    Re_p = rho eps U d / mu and the Ergun ratio 1.75 rho eps U d / (150 (1 - eps) mu) exactly
    (1e-12 relative); the near cells are those whose centres lie within a diameter of the
    sphere's surface (counted here by the same rule)."""
    import h5py
    n, L, d, U, eps = 12, 0.012, 1e-3, 0.3, 0.4
    h = L / n
    c = (np.indices((n, n, n)).reshape(3, -1).T + 0.5) * h
    centre, radius = np.array([0.006, 0.006, 0.006]), 0.002
    path = tmp_path / "snap.h5"
    with h5py.File(path, "w") as f:
        u = np.zeros((n, n, n, 3))
        u[..., 2] = U
        f["fluid/velocity"], f["fluid/voidage"] = u, np.full((n, n, n), eps)
        f["particles/position"], f["particles/velocity"] = c, np.zeros_like(c)
        f["intruder/position"], f["intruder/radius"] = centre, radius
        f.attrs["time"] = 0.01
    r = ge.drag_regime(path, d, 1.2, 1.8e-5, (L, L, L))
    gap = np.linalg.norm(c - centre, axis=1) - radius
    assert r["cells"] == int(((gap > 0) & (gap < 2 * radius)).sum()) > 0
    assert r["slip"] == pytest.approx(U, rel=1e-12)
    assert r["re_p"] == pytest.approx(1.2 * eps * U * d / 1.8e-5, rel=1e-12)
    assert r["inertial"] == pytest.approx(1.75 * 1.2 * eps * U * d / (150 * 0.6 * 1.8e-5), rel=1e-12)
    assert ge.kozeny(0.6) == pytest.approx(0.4 ** 3 / 0.36, rel=1e-12)
