"""Unit tests of dpib_taichi.analysis (kinematics, KD fit, plots): numpy/h5py only, no Taichi.

Every test states its reference and tolerance. Synthetic trajectories come from the
Katsuragi-Durian (KD) law integrated here with an independent RK4 (not the package's).

Parameters at the paper's 1 cm glass-intruder scale: m = 2500 kg/m^3 * pi (0.01 m)^3 / 6
= 1.309e-3 kg; d1 = 0.015 m, of the order (rho_b / rho_g) D_b ~ 1.6 cm that Katsuragi &
Durian (PRE 2013) find for the inertial drag length; k = 3 N/m, so that the friction k|z|
equals the weight m g = 0.0128 N at |z| ~ 4 mm, i.e. both terms matter over the 1-3 cm
penetrations of the paper (Fig. 7: the 4 m/s impact reaches about half the 6.3 cm bed).
"""
from __future__ import annotations

import math

import h5py
import numpy as np
import pytest

from dpib_taichi.analysis import kd_fit, kinematics as kin

G = 9.81
M = kin.intruder_mass(0.01, 2500.0)
R = 0.005
D1, K = 0.015, 3.0
Z_S = 0.0634  # the paper's static bed depth (m)


def rk4_kd(v0, d1=D1, k=K, m=M, g=G, dt=1e-6, every=20):
    """Independent RK4 of m dv/dt = -m g + (m/d1) v^2 + k|z| (upward positive) from z = 0.

    Returns rows (every `every` steps) up to the last step with v < 0: t, z, v, a + g.
    """
    def acc(z, v):
        return -g + v * v / d1 + (k / m) * (-z) if z <= 0.0 else -g

    t, z, v = 0.0, 0.0, v0
    rows = [(t, z, v)]
    i = 0
    while True:
        a1 = acc(z, v)
        a2 = acc(z + 0.5 * dt * v, v + 0.5 * dt * a1)
        a3 = acc(z + 0.5 * dt * (v + 0.5 * dt * a1), v + 0.5 * dt * a2)
        a4 = acc(z + dt * (v + 0.5 * dt * a2), v + dt * a3)
        zn = z + dt / 6.0 * (v + 2 * (v + 0.5 * dt * a1) + 2 * (v + 0.5 * dt * a2) + v + dt * a3)
        vn = v + dt / 6.0 * (a1 + 2 * a2 + 2 * a3 + a4)
        if vn >= 0.0:
            break
        t, z, v = t + dt, zn, vn
        i += 1
        if i % every == 0:
            rows.append((t, z, v))
    t, z, v = (np.array(c) for c in zip(*rows))
    a_plus_g = v * v / d1 + (k / m) * np.abs(z)
    return t, z, v, a_plus_g


def synthetic_record(v0, dt_row=2e-5, t_free=2e-3, t_post=0.02, gas_share=0.03,
                     osc_amp=4e-4, osc_omega=2 * math.pi * 200.0):
    """A run-like record: free fall, KD penetration, then an oscillation about the stop.

    Returns raw-clock time (contact at t = 0.01 s), centre position (n, 3), velocity (n, 3),
    force_contact, force_fluid (n, 3), and the true (t_stop, z_stop) from contact.
    The gas carries gas_share of the vertical force during penetration. After the stop:
    z = z_stop + osc_amp (1 - cos(W tau)) / 2 (peak-to-peak osc_amp), with the forces that
    produce it (a + g = g + osc_amp W^2 cos(W tau) / 2).
    """
    t_pen, z_pen, v_pen, apg_pen = rk4_kd(v0, dt=dt_row / 20, every=20)
    t_pre = -np.arange(int(round(t_free / dt_row)), 0, -1) * dt_row
    z_pre = v0 * t_pre - 0.5 * G * t_pre ** 2
    v_pre = v0 - G * t_pre
    # stop: extrapolate linearly from the last penetration rows (v -> 0)
    dvdt = (v_pen[-1] - v_pen[-2]) / (t_pen[-1] - t_pen[-2])
    t_stop_true = t_pen[-1] - v_pen[-1] / dvdt
    z_stop = z_pen[-1] + 0.5 * v_pen[-1] * (t_stop_true - t_pen[-1])
    tau = np.arange(1, int(round(t_post / dt_row)) + 1) * dt_row
    z_post = z_stop + 0.5 * osc_amp * (1.0 - np.cos(osc_omega * tau))
    v_post = 0.5 * osc_amp * osc_omega * np.sin(osc_omega * tau)
    apg_post = G + 0.5 * osc_amp * osc_omega ** 2 * np.cos(osc_omega * tau)
    t = np.concatenate((t_pre, t_pen, t_stop_true + tau))
    z = np.concatenate((z_pre, z_pen, z_post))
    v = np.concatenate((v_pre, v_pen, v_post))
    apg = np.concatenate((np.zeros_like(t_pre), apg_pen, apg_post))
    n = t.shape[0]
    pos = np.zeros((n, 3))
    pos[:, 0] = pos[:, 1] = 0.03
    pos[:, 2] = Z_S + R + z
    vel = np.zeros((n, 3))
    vel[:, 2] = v
    fz = M * apg
    fc = np.zeros((n, 3))
    ff = np.zeros((n, 3))
    share = np.where(t > t_stop_true, 0.0, gas_share)
    fc[:, 2] = (1.0 - share) * fz
    ff[:, 2] = share * fz
    return t + 0.01, pos, vel, fc, ff, t_stop_true, z_stop


# ----------------------------------------------------------------------------- KD fit


def test_kd_fit_recovers_d1_and_k():
    """Reference: the d1, k that generated the RK4 trajectory. Tolerance: 2% (brief); the
    law is exact for the data, so the recovered values agree to ~1e-8."""
    t, z, v, apg = rk4_kd(-1.5)
    fit = kd_fit.fit_kd(t, z, v, apg, M)
    assert abs(fit.d1 / D1 - 1.0) < 0.02
    assert abs(fit.k / K - 1.0) < 0.02
    assert abs(fit.d1 / D1 - 1.0) < 1e-6 and abs(fit.k / K - 1.0) < 1e-6
    assert fit.r2 > 0.999999
    assert fit.n == t.shape[0]


def test_kd_fit_uncertainties_cover_truth():
    """Reference: true d1, k. Gaussian noise of 2 m/s^2 on a + g (peak a + g ~ 150 m/s^2).
    Over 200 noise realisations the 1-sigma intervals must contain the truth in 58-78% of
    cases (68% expected; +-3 binomial standard deviations of 3.3%), the 2-sigma ones in
    >= 90%, and each fit must stay within 2% of the truth."""
    t, z, v, apg = rk4_kd(-1.5)
    rng = np.random.default_rng(12345)
    hit1 = np.zeros(2)
    hit2 = np.zeros(2)
    n_rep = 200
    for _ in range(n_rep):
        fit = kd_fit.fit_kd(t, z, v, apg + rng.normal(0.0, 2.0, apg.shape), M)
        err = np.array([abs(fit.d1 - D1) / fit.sigma_d1, abs(fit.k - K) / fit.sigma_k])
        hit1 += err <= 1.0
        hit2 += err <= 2.0
        assert abs(fit.d1 / D1 - 1.0) < 0.02 and abs(fit.k / K - 1.0) < 0.02
    assert np.all((hit1 / n_rep > 0.58) & (hit1 / n_rep < 0.78)), hit1
    assert np.all(hit2 / n_rep >= 0.90), hit2
    # with the true per-row sigma, absolute_sigma gives about the same errors
    fa = kd_fit.fit_kd(t, z, v, apg + rng.normal(0.0, 2.0, apg.shape), M, sigma=2.0,
                       absolute_sigma=True)
    fr = kd_fit.fit_kd(t, z, v, apg + rng.normal(0.0, 2.0, apg.shape), M)
    assert 0.8 < fa.sigma_k / fr.sigma_k < 1.25


def test_kd_closed_form_depth_matches_integration():
    """Reference: the closed form u^2(x) root against the package's and this file's RK4 stop
    depth. Tolerance: 1e-6 relative (RK4 with dt = 1e-6 s is far more accurate)."""
    for v0 in (0.0, 0.5, 2.0, 4.04):
        d = kd_fit.kd_penetration_depth(v0, D1, K, M)
        *_, t_stop, z_stop = kd_fit.kd_integrate(-v0, D1, K, M, dt=1e-6)
        assert abs(-z_stop / d - 1.0) < 1e-6
        assert abs(kd_fit.kd_v2_of_depth(d, v0, D1, K, M)) < 1e-9
        assert t_stop > 0.0
    t, z, v, apg = rk4_kd(-2.0)
    assert abs(-z[-1] / kd_fit.kd_penetration_depth(2.0, D1, K, M) - 1.0) < 1e-3


def test_uehara_depth_solves_implicit_law():
    """Reference: d = C (h + d)^(1/3) with C = 0.14/mu (rho_b/rho_g)^(1/2) D_b^(2/3),
    h = v0^2/(2g); at v0 = 0 the root is C^(3/2). Tolerance: 1e-10 relative."""
    args = dict(diameter=0.01, density_ball=2500.0, density_bulk=1550.0, friction=0.45)
    c = 0.14 / 0.45 * math.sqrt(2500.0 / 1550.0) * 0.01 ** (2.0 / 3.0)
    assert abs(kd_fit.uehara_depth(0.0, **args) / c ** 1.5 - 1.0) < 1e-10
    for v0 in (0.5, -2.0, 4.04):
        d = kd_fit.uehara_depth(v0, **args)
        h = v0 * v0 / (2 * G)
        assert abs(d / (c * (h + d) ** (1.0 / 3.0)) - 1.0) < 1e-10


# ----------------------------------------------------------------------------- kinematics


def test_stopping_time_damped_oscillator():
    """Reference: z = -A exp(-gamma t) sin(w t) has v = 0 (negative to positive) at
    t* = atan(w/gamma)/w. Tolerance: one row spacing (brief) and the linear-interpolation
    bound (dt^2/8) max|v''| / |v'(t*)| (plus rounding)."""
    amp, gam, w, dt = 0.01, 20.0, 2 * math.pi * 15.0, 7e-4
    t = np.arange(0.0, 0.2, dt) + 0.3 * dt
    v = -amp * np.exp(-gam * t) * (w * np.cos(w * t) - gam * np.sin(w * t))
    t_ref = math.atan(w / gam) / w
    t_stop, j = kin.stopping_time(t, v)
    assert t[j - 1] < t_ref <= t[j]
    tf = np.linspace(t_ref - dt, t_ref + dt, 2001)
    vf = -amp * np.exp(-gam * tf) * (w * np.cos(w * tf) - gam * np.sin(w * tf))
    v1 = np.gradient(vf, tf)
    bound = dt ** 2 / 8 * np.abs(np.gradient(v1, tf)).max() / abs(v1[1000])
    assert abs(t_stop - t_ref) <= dt
    assert abs(t_stop - t_ref) <= 1.05 * bound + 1e-12
    # never moving upward again: no stop
    assert math.isnan(kin.stopping_time(t, -np.ones_like(t))[0])


def test_first_contact_and_depth_origin():
    """Reference: a ballistic fall of the centre Z(t) = Z0 + V0 t - g t^2/2 reaching
    Z - R = z_s at a known time; a contact force switched on at a chosen row. Tolerances:
    force method exact (that row's time); geometry within the linear-interpolation error
    of the quadratic gap (g dt^2/8 / |V| in time, < 1e-7 s here)."""
    dt, z0, v_init = 1e-4, 0.08, -1.0
    t = np.arange(0.0, 0.05, dt)
    zc = z0 + v_init * t - 0.5 * G * t ** 2
    # Z - R = Z_S: 0.5 g t^2 - v_init t - (z0 - R - Z_S) = 0
    gap0 = z0 - R - Z_S
    t_geo = (v_init + math.sqrt(v_init ** 2 + 2 * G * gap0)) / G
    pos = np.zeros((t.shape[0], 3))
    pos[:, 2] = zc
    vel = np.zeros_like(pos)
    vel[:, 2] = v_init - G * t
    fc = np.zeros_like(pos)
    i_force = int(np.ceil(t_geo / dt)) + 2  # contact force starts two rows after touching
    fc[i_force:, 2] = 0.02
    k = kin.compute_kinematics(t, pos, vel, fc, None, M, Z_S, R)
    assert k.contact_source == "force" and k.i_contact == i_force
    assert k.t_contact == t[i_force]
    kg = kin.compute_kinematics(t, pos, vel, fc, None, M, Z_S, R, contact="geometry")
    assert kg.contact_source == "geometry"
    assert abs(kg.t_contact - t_geo) < 1e-7
    # depth origin: z of the bottom point is zero at geometric contact, centre is R higher
    assert abs(np.interp(0.0, kg.t, kg.z)) < 1e-8
    kc = kin.compute_kinematics(t, pos, vel, fc, None, M, Z_S, R, contact="geometry",
                                point="centre")
    np.testing.assert_allclose(kc.z - kg.z, R, rtol=0, atol=1e-15)
    # no contact force at all: auto falls back to geometry
    assert kin.compute_kinematics(t, pos, vel, 0 * fc, None, M, Z_S, R).contact_source == "geometry"
    # v0 is the velocity at contact
    assert abs(kg.v0 - (v_init - G * t_geo)) < G * dt


def test_force_ratio_and_net_acceleration():
    """Reference: hand-built forces. F_contact,z = 1 N on rows 2..9 (0 elsewhere),
    F_gas,z = -0.05 N everywhere except 0.2 N on row 5. Tolerance: exact (1e-12)."""
    n = 12
    t = np.arange(n) * 1e-3
    fc = np.zeros((n, 3))
    ff = np.zeros((n, 3))
    fc[2:10, 2] = 1.0
    ff[:, 2] = -0.05
    ff[5, 2] = 0.2
    pos = np.zeros((n, 3))
    pos[:, 2] = Z_S + R - 1e-3 * np.arange(n)
    vel = np.zeros((n, 3))
    vel[:, 2] = -1.0
    vel[9:, 2] = 0.5  # stop between rows 8 and 9
    k = kin.compute_kinematics(t, pos, vel, fc, ff, M, Z_S, R)
    assert k.i_contact == 2
    assert np.all(np.isnan(k.force_ratio[:2])) and np.all(np.isnan(k.force_ratio[10:]))
    np.testing.assert_allclose(k.force_ratio[2:10], [0.05] * 3 + [0.2] + [0.05] * 4,
                               atol=1e-12)
    np.testing.assert_allclose(k.a_plus_g, (fc[:, 2] + ff[:, 2]) / M, rtol=1e-12)
    s = kin.force_ratio_stats(k)
    # penetration: t from 0 (row 2) to t_stop (between rows 8 and 9) -> rows 2..8
    assert abs(s["force_ratio_peak"] - 0.2) < 1e-12
    assert abs(s["force_ratio_mean"] - (6 * 0.05 + 0.2) / 7) < 1e-12
    # trapezoid over rows 2..8 of |F_gas| / |F_contact|: (0.05*4 + (0.05+0.2)/2*2) / 6
    assert abs(s["impulse_ratio"] - (4 * 0.05 + 0.25) / 6) < 1e-12


def test_summary_of_synthetic_record():
    """Reference: the synthetic record's known stop (KD law), post-stop oscillation of
    peak-to-peak 0.4 mm and rebound speed A W / 2, end depth. Tolerances: t_stop within one
    row (2e-5 s); z_stop within 1e-6 m; oscillation and rebound within 1% (sampling)."""
    t, pos, vel, fc, ff, t_stop, z_stop = synthetic_record(-1.5)
    k = kin.compute_kinematics(t, pos, vel, fc, ff, M, Z_S, R)
    s = kin.summary(k)
    assert k.contact_source == "force"
    assert abs(s["v0"] + 1.5) < 1e-9
    assert abs(s["t_stop"] - t_stop) < 2e-5
    assert abs(s["z_stop"] - z_stop) < 1e-6
    assert abs(s["oscillation_ptp"] / 4e-4 - 1.0) < 0.01
    assert abs(s["rebound_speed"] / (0.5 * 4e-4 * 2 * math.pi * 200.0) - 1.0) < 0.01
    assert s["final_depth"] == pytest.approx(-k.z[-1])
    assert abs(s["force_ratio_mean"] / (0.03 / 0.97) - 1.0) < 1e-9
    # the KD fit on the analysed record (a + g from the forces) recovers d1 and k within 2%
    fit = kd_fit.fit_kd(k.t, k.z, k.v, k.a_plus_g, M, t_stop=k.t_stop)
    assert abs(fit.d1 / D1 - 1.0) < 0.02 and abs(fit.k / K - 1.0) < 0.02


# ----------------------------------------------------------------------------- run files


def write_run(path, v0=-1.5, with_surface_attr=False, lattice=True):
    """A small run.h5 in the run file's layout (docs/runfile.md) (intruder series, scene, one snapshot)."""
    t, pos, vel, fc, ff, *_ = synthetic_record(v0)
    scene = (
        'name = "unit_impact"\n[domain]\nsize = [0.06, 0.06, 0.12]\n'
        "gravity = [0.0, 0.0, -9.81]\n"
        "[particles]\ndiameter = 5.0e-4\ndensity = 2500.0\n"
        f"[intruder]\ndiameter = 0.01\ndensity = 2500.0\nposition = [0.03, 0.03, 0.08]\n"
        f"velocity = [0.0, 0.0, {v0}]\nmode = \"free\"\n"
    )
    r = 2.5e-4
    nx, nz = 12, 10
    ix, iy, iz = np.meshgrid(np.arange(nx), np.arange(nx), np.arange(nz), indexing="ij")
    ppos = np.column_stack([(2 * ix.ravel() + 1) * r, (2 * iy.ravel() + 1) * r,
                            (2 * iz.ravel() + 1) * r])
    with h5py.File(path, "w") as f:
        f.attrs["scene"] = scene
        f.attrs["version"] = "test"
        f.attrs["status"] = "finished"
        if with_surface_attr:
            f.attrs["bed_surface"] = Z_S
        g = f.create_group("intruder")
        g["time"] = t
        g["position"] = pos
        g["velocity"] = vel
        g["force_contact"] = fc
        g["force_fluid"] = ff
        snap = f.create_group("snapshots/000000")
        snap.attrs["time"] = 0.0
        snap["particles/position"] = ppos
        snap["particles/velocity"] = np.zeros_like(ppos)
        snap["particles/angular_velocity"] = np.zeros_like(ppos)
        snap["particles/radius"] = np.full(ppos.shape[0], r)
    return 2 * nz * r  # top of the lattice


def test_load_run_round_trip(tmp_path):
    """Reference: the arrays and scene written with h5py. Tolerances: arrays exact; mass
    = rho pi D^3/6 to 1e-12; bed surface from the attribute exactly, and from a simple cubic
    particle stack (top of the top layer, 5 mm) within 1% of a particle diameter."""
    p1 = tmp_path / "a" / "run.h5"
    p1.parent.mkdir()
    write_run(p1, with_surface_attr=True)
    run = kin.load_run(p1)
    assert run.bed_surface == Z_S and run.bed_surface_source == "attribute"
    assert abs(run.mass / (2500.0 * math.pi * 0.01 ** 3 / 6) - 1.0) < 1e-12
    assert run.radius == 0.005 and run.gravity == 9.81
    assert run.position.shape == (run.time.shape[0], 3)
    assert run.scene["intruder"]["mode"] == "free" and run.attrs["status"] == "finished"
    t, pos, *_ = synthetic_record(-1.5)
    np.testing.assert_array_equal(run.time, t)
    np.testing.assert_array_equal(run.position, pos)

    p2 = tmp_path / "b" / "run.h5"
    p2.parent.mkdir()
    top = write_run(p2, with_surface_attr=False)
    run2 = kin.load_run(p2)
    assert run2.bed_surface_source == "snapshot"
    assert abs(run2.bed_surface - top) < 0.01 * 5e-4
    assert abs(kin.load_run(p2, surface_method="quantile").bed_surface - top) < 1e-12
    assert kin.load_run(p2, bed_surface=0.01).bed_surface == 0.01

    k, s = kin.analyse_run(p1)
    assert s["label"] == "unit_impact" and abs(s["v0"] + 1.5) < 1e-9
    csv_path = kin.write_summary_csv([s, kin.summary(kin.run_kinematics(run2))],
                                     tmp_path / "sweep.csv")
    lines = csv_path.read_text().splitlines()
    assert len(lines) == 3 and lines[0].startswith("label,v0,")


# ----------------------------------------------------------------------------- plots


def test_plots_are_written(tmp_path):
    """Reference: none (smoke test). The PNGs exist and are non-empty for one run (from a
    run file) and for a 3-run sweep (Kinematics objects) with the KD and Uehara overlays."""
    from dpib_taichi.analysis import plots

    p = tmp_path / "run.h5"
    write_run(p, with_surface_attr=True)
    paths = plots.plot_run(p, tmp_path / "one")
    assert len(paths) == 4
    assert all(q.exists() and q.stat().st_size > 1000 for q in paths)

    ks = []
    for v0 in (-0.5, -1.5, -3.0):
        t, pos, vel, fc, ff, *_ = synthetic_record(v0)
        ks.append(kin.compute_kinematics(t, pos, vel, fc, ff, M, Z_S, R, label=f"v0={v0}"))
    paths = plots.plot_sweep(ks, tmp_path / "sweep", kd=(D1, K),
                             uehara=dict(diameter=0.01, density_ball=2500.0,
                                         density_bulk=1550.0, friction=0.45))
    names = {q.name for q in paths}
    assert names == {f"sweep_{n}.png" for n in ("z_t", "v_t", "a_plus_g_t", "end_oscillation",
                                                  "force_ratio", "stopping_time",
                                                  "final_depth")}
    assert all(q.exists() and q.stat().st_size > 1000 for q in paths)
