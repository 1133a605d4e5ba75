"""Binary collisions against the analytic linear spring-dashpot (docs/numerics.md).

Reference: for the linear spring-dashpot with eta_n = 2 c_n sqrt(m_eff k_n),
the normal restitution is exactly e_n and the contact lasts
t_c = pi / sqrt(k_n/m_eff - (eta_n/(2 m_eff))^2) (contact ends when the overlap
returns to zero). Walton (1993) gives the oblique-impact tangential
restitution of the contact-point velocity that the Cundall-Strack spring
with Coulomb cap approximates.
"""

import numpy as np
import pytest

from tests.support import GLASS, TABLE1, scene_from, started_model, track
from dpib_taichi.scene import derived as dv

R = 2.5e-4
BOX = [0.004, 0.004, 0.004]
ALL_WALLS = ["x-", "x+", "y-", "y+", "z-", "z+"]


def pair_scene(e_n, steps_per_tc, wall=False, v_t_over_v_n=0.0, mu=0.1, e_t=0.33, v_n=0.1, dem_dt=None):
    """Two beads head on, or one bead onto the floor; dt = t_c,min / steps_per_tc (t_c,min is the
    bead-bead t_c even with one bead), or dem_dt when given."""
    c = dict(TABLE1, e_n=e_n, e_t=e_t, friction=mu)
    if wall:
        # one bead moving down onto the floor z- (no gravity): starts just clear of the wall
        pos = [[0.002, 0.002, R + 0.2 * v_n * 1e-4]]
        vel = [[v_t_over_v_n * v_n, 0.0, -v_n]]
        walls = ["z-"]
    else:
        gap = 0.2 * v_n * 1e-4
        pos = [[0.002 - R - gap, 0.002, 0.002], [0.002 + R + gap, 0.002, 0.002]]
        vel = [[v_n / 2, 0.0, 0.0], [-v_n / 2, 0.0, 0.0]]
        walls = []
    return scene_from(dict(size=BOX, walls=walls, gravity=[0.0, 0.0, 0.0]),
                      dict(density=GLASS["density"], diameter=2 * R, positions=pos, velocities=vel),
                      c, dict(end=1e-3, dem_dt=dem_dt) if dem_dt else dict(end=1e-3, dem_steps_per_collision=steps_per_tc))


def crossing_times(t, delta):
    """Start and end of the contact from the free-flight asymptotes (exact for straight flight).

    Before and after the contact the beads fly straight, so delta is linear in
    t there; extrapolating the first two and the last two samples to delta = 0
    gives the contact's start and end without any interpolation error.
    """
    idx = np.nonzero(delta > 0)[0]
    b = idx[-1]
    rate_in = (delta[1] - delta[0]) / (t[1] - t[0])
    t_in = t[0] - delta[0] / rate_in
    rate_out = (delta[-1] - delta[-2]) / (t[-1] - t[-2])
    t_out = t[-1] - delta[-1] / rate_out
    return t_in, t_out, b


def collide(e_n, steps_per_tc, wall=False):
    """Returns (measured e_n, measured duration, analytic t_c), at dt = t_c / steps_per_tc of the
    pair itself (the bead-wall t_c, with m_eff = m, for the wall: the scene's own dt would be the
    shorter bead-bead t_c over steps_per_tc)."""
    sc = pair_scene(e_n, steps_per_tc, wall=wall)
    law = sc.law_pw if wall else sc.law_pp
    mass = dv.sphere_mass(2 * R, GLASS["density"])
    m_eff = mass if wall else mass / 2
    tc = law.t_c(m_eff)
    if wall:
        sc = pair_scene(e_n, steps_per_tc, wall=wall, dem_dt=tc / steps_per_tc)
    m = started_model(sc)
    assert abs(m.dt * steps_per_tc / tc - 1.0) < 1e-12
    n = int(3.0 * tc / m.dt) + 20
    x, v, _, _ = track(m, n)
    t = m.dt * np.arange(1, n + 1)
    if wall:
        delta = R - x[:, 0, 2]
        v_before, v_after = -0.1, v[-1, 0, 2]
    else:
        delta = 2 * R - np.linalg.norm(x[:, 1] - x[:, 0], axis=1)
        v_before = -0.1
        v_after = v[-1, 1, 0] - v[-1, 0, 0]
    t_in, t_out, last = crossing_times(t, delta)
    assert last < n - 2, "contact did not end inside the tracked window"
    return -v_after / v_before, t_out - t_in, tc


@pytest.mark.parametrize("wall", [False, True], ids=["bead-bead", "bead-wall"])
@pytest.mark.parametrize("e_n", [0.3, 0.7, 0.97])
def test_normal_restitution_and_duration(e_n, wall):
    """e_n within 1% and contact duration within 2.5% of t_c at dt = t_c/50; both errors fall with dt.

    Reference: the analytic linear spring-dashpot (module docstring). The method
    (velocity Verlet, predicted dashpot velocity, contact window integrated
    exactly; see dpib_taichi.physics.dem.laws) is second order: we assert an
    observed order (least-squares slope over dt = t_c/50, /100, /200) of at
    least 1.8 for both errors (measured: 1.9-2.1).
    """
    runs = [collide(e_n, n, wall) for n in (50, 100, 200)]
    tc = runs[0][2]
    err_e = np.array([abs(e - e_n) / e_n for e, _, _ in runs])
    err_t = np.array([abs(d - tc) / tc for _, d, _ in runs])
    log_dt = np.log([1 / 50, 1 / 100, 1 / 200])
    order_e = np.polyfit(log_dt, np.log(err_e), 1)[0]
    order_t = np.polyfit(log_dt, np.log(err_t), 1)[0]
    print(f"e_n={e_n} wall={wall}: e err {err_e}, t_c err {err_t}, orders {order_e:.2f}, {order_t:.2f}")
    assert err_e[0] < 0.01
    assert err_t[0] < 0.025
    assert order_e > 1.8
    assert order_t > 1.8


def walton_beta(ratio, mu, e_n, e_t):
    """Walton (1993): beta = e_t when sticking, -1 + 3.5 mu (1 + e_n) / (v_t/v_n) when sliding."""
    return min(e_t, -1.0 + 3.5 * mu * (1.0 + e_n) / ratio)


@pytest.mark.parametrize("ratio", [0.1, 0.2, 1.0, 2.0, 5.0])
def test_oblique_wall_impact_walton(ratio):
    """Tangential restitution of the contact-point velocity against Walton's model within 0.03.

    Bead on the floor z- (normal +z), no spin, v_t/v_n = ratio, mu = 0.1,
    e_n = 0.97, e_t = 0.33. The contact-point tangential velocity is
    u = v_x - R w_y; beta = -u_after / u_before. Also |F_t| <= mu |F_n| at every step, to the
    round-off of the stored force (1e-12 relative; 4 ulp of f32 where f is f32: time.precision =
    "mixed" stores the force the law gives in f64 rounded to f32).
    """
    mu, e_n, e_t = 0.1, 0.97, 0.33
    sc = pair_scene(e_n, 50, wall=True, v_t_over_v_n=ratio, mu=mu, e_t=e_t)
    m = started_model(sc)
    tc = sc.law_pw.t_c(dv.sphere_mass(2 * R, GLASS["density"]))
    n = int(3.0 * tc / m.dt) + 20
    x, v, w, f = track(m, n)
    u_before = ratio * 0.1
    u_after = v[-1, 0, 0] - R * w[-1, 0, 1]
    beta = -u_after / u_before
    expect = walton_beta(ratio, mu, e_n, e_t)
    print(f"v_t/v_n={ratio}: beta={beta:.4f} Walton={expect:.4f}")
    assert abs(beta - expect) < 0.03
    in_contact = (R - x[:, 0, 2]) > 0
    f_t = np.linalg.norm(f[in_contact][:, 0, :2], axis=1)
    f_n = np.abs(f[in_contact][:, 0, 2])
    rel = max(1e-12, 4 * float(np.finfo(f.dtype).eps))
    print(f"  max |F_t| / (mu |F_n|) - 1 = {np.max(f_t / (mu * f_n)) - 1:.3g} (bound {rel:.3g})")
    assert np.all(f_t <= mu * f_n * (1 + rel) + 1e-300)


def test_sliding_bead_ends_rolling_at_five_sevenths():
    """A bead sliding without spin on the floor ends rolling without slip at 5/7 v0 within 1%.

    Reference: rigid-body mechanics of a solid sphere (I = 2/5 m R^2) with
    Coulomb friction; angular momentum about the contact point is conserved.
    """
    v0 = 0.05
    mass = dv.sphere_mass(2 * R, GLASS["density"])
    z_eq = R - mass * 9.81 / TABLE1["k_n"]  # resting overlap m g / k_n
    sc = scene_from(dict(size=BOX, walls=ALL_WALLS, gravity=[0.0, 0.0, -9.81]),
                    dict(density=GLASS["density"], diameter=2 * R, positions=[[0.0008, 0.002, z_eq]],
                         velocities=[[v0, 0.0, 0.0]]),
                    TABLE1, dict(end=1.0, dem_steps_per_collision=20))
    m = started_model(sc)
    t_roll = (2.0 / 7.0) * v0 / (TABLE1["friction"] * 9.81)
    n = int(2.0 * t_roll / m.dt)
    _, v, w, _ = track(m, n, every=n // 10)
    vx, slip = v[-1, 0, 0], v[-1, 0, 0] - R * w[-1, 0, 1]
    print(f"v/v0 = {vx / v0:.5f} (5/7 = {5 / 7:.5f}), slip {slip:.2e} m/s")
    assert abs(vx / (5.0 / 7.0 * v0) - 1.0) < 0.01
    assert abs(slip) < 0.01 * v0
