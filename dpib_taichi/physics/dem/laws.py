"""Contact laws as pure Taichi functions (also callable from Python via ti.pyfunc).

Linear spring-dashpot with Cundall-Strack tangential history (Xu et al. 2013,
Eqs. 3-4). For a pair (a, b) with unit normal n from b to a,
overlap delta = R_a + R_b - |r_a - r_b| > 0 and effective mass m_eff:

  contact-point relative velocity
      v_rel = v_a - v_b + n x (R_a w_a + R_b w_b)        [R_b w_b = 0, v_b = 0 for a wall]
      v_n = v_rel . n,  v_t = v_rel - v_n n
  normal force on a (no clamp: the analytic e_n and t_c hold for it)
      F_n = (k_n delta - eta_n v_n) n
  tangential spring: the stored displacement is first turned into the current
  tangent plane (projected, then rescaled to its old length), then
      d_t <- d_t + v_t dt,   F_t = -k_t d_t - eta_t v_t
  Coulomb cap: if |F_t| > friction |F_n| then F_t <- friction |F_n| F_t/|F_t| and the spring
  is reset to match the cap, d_t = -(F_t + eta_t v_t)/k_t.
  torque on a: T_a = (-R_a n) x F_t (lever from a's centre to the contact point).

eta_n = 2 c_n sqrt(m_eff k_n), eta_t = 2 c_t sqrt((2/7) m_eff k_t) with the
damping ratios c_n, c_t of :mod:`dpib_taichi.scene.derived`.

Contact start and end inside a step. In velocity Verlet the force evaluated
at t^{n+1} acts as the impulse F dt over the window s = t - t^{n+1} in
[-dt/2, dt/2]. The dashpot force jumps at delta = 0, so a contact that
starts or ends inside the window gets an impulse wrong by up to
eta_n |v_n| dt/2: a first-order, phase-dependent error in e_n (about 4% at
t_c/50 for e_n = 0.3). We integrate the force law exactly over the part of
the window in contact, with delta linear in time, delta(s) = delta0 + delta' s,
delta' = -v_n:
    [a, b] = window part with delta(s) > 0
    F_n dt = k_n (delta0 (b - a) + delta' (b^2 - a^2)/2) + eta_n delta' (b - a)
which is k_n delta0 + eta_n delta' (the plain law) when the whole window is in
contact. The tangential force acts over the same fraction phi = (b - a)/dt
(d_t grows by v_t phi dt). Pairs whose gap closes inside the window
(delta0 > -delta' dt/2) therefore count as contacts already. Both e_n and t_c
then converge at second order in dt.

Dashpot velocity. Velocity Verlet evaluates F^{n+1} with the half-step
velocity v^{n+1/2}, which lags t^{n+1} by dt/2 and makes every dashpot a
first-order error (1.6% in e_n = 0.3 at t_c/50). The dashpots and the
window use the predicted velocity v^{n+1/2} + (dt/2) F^n/m, which is
v(t^{n+1}) + O(dt^2); the tangential displacement advances with the
half-step velocity (midpoint rule).
"""
import taichi as ti

vec3 = ti.types.vector(3, float)


@ti.pyfunc
def rotate_into_plane(d_t, n):
    """Project d_t onto the plane normal to n, keeping its length (frame rotation)."""
    d_len2 = d_t.dot(d_t)
    out = d_t
    if d_len2 > 0.0:  # a new contact has nothing to turn
        proj = d_t - d_t.dot(n) * n
        p_len2 = proj.dot(proj)
        out = proj
        if p_len2 > 0.0 and p_len2 != d_len2:
            out = proj * ti.sqrt(d_len2 / p_len2)
    return out


@ti.pyfunc
def contact_window(delta0, v_n, dt):
    """Part [a, b] of the kick window [-dt/2, dt/2] in contact; returns (a, b), b < a when none.

    delta0: overlap at the window centre (m, may be negative); v_n: normal
    relative velocity (m/s, negative approaching); dt (s). dt = 0: the instant.
    """
    h = 0.5 * dt
    a, b = -h, h
    rate = -v_n  # d(delta)/dt
    if dt == 0.0:
        if delta0 <= 0.0:
            a, b = 1.0, 0.0
    elif rate > 0.0:
        a = ti.max(-h, -delta0 / rate)
    elif rate < 0.0:
        b = ti.min(h, -delta0 / rate)
    elif delta0 <= 0.0:
        a, b = 1.0, 0.0
    return a, b


@ti.pyfunc
def damping_coefficients(c_n, c_t, k_n, k_t, inv_m_sum):
    """(eta_n, eta_t) for a pair with 1/m_eff = inv_m_sum = 1/m_a + 1/m_b (1/m_a for a wall).

    eta_n = 2 c_n sqrt(k_n m_eff), eta_t = 2 c_t sqrt((2/7) k_t m_eff); one rsqrt gives sqrt(m_eff).
    """
    s = ti.rsqrt(inv_m_sum)
    return 2.0 * c_n * ti.sqrt(k_n) * s, 2.0 * c_t * ti.sqrt(2.0 / 7.0 * k_t) * s


@ti.pyfunc
def spring_dashpot(delta, n, v_half, v_rel, d_t_old, k_n, k_t, eta_n, eta_t, friction, dt):
    """Forces of one contact over one kick window: returns (f_n along n, F_t, new d_t, phi).

    delta: overlap at the window centre (m; may be slightly negative for a
    contact that starts inside the window); n: unit normal from b to a; v_half:
    contact-point velocity of a relative to b at the half step t^{n+1/2} (m/s;
    advances d_t, midpoint rule); v_rel: the same predicted at t^{n+1}
    (dashpots, window; see the module docstring); d_t_old: stored
    tangential displacement (m); k_n, k_t (N/m); eta_n, eta_t dashpots (kg/s,
    from damping_coefficients); friction the Coulomb coefficient (-); dt (s). phi in [0, 1] is the
    fraction of the window in contact (0: no contact, forces zero).
    """
    v_n = v_rel.dot(n)
    v_t = v_rel - v_n * n
    f_n = 0.0
    phi = 0.0
    h = 0.5 * dt
    if delta > ti.abs(v_n) * h:  # in contact over the whole window: the plain law
        phi = 1.0
        f_n = k_n * delta - eta_n * v_n
    else:
        a, b = contact_window(delta, v_n, dt)
        if b > a:
            if dt > 0.0:
                phi = (b - a) / dt
                f_n = (k_n * (delta * (b - a) - v_n * (b * b - a * a) * 0.5) - eta_n * v_n * (b - a)) / dt
            else:
                phi = 1.0
                f_n = k_n * delta - eta_n * v_n
    f_t = ti.Vector([0.0, 0.0, 0.0])
    d_t = ti.Vector([0.0, 0.0, 0.0])
    if phi > 0.0:
        v_th = v_half - v_half.dot(n) * n
        d_t = rotate_into_plane(d_t_old, n) + v_th * (phi * dt)
        f_t = phi * (-k_t * d_t - eta_t * v_t)
        cap = friction * ti.abs(f_n)
        ft2 = f_t.dot(f_t)
        if ft2 > cap * cap:
            if ft2 > 0.0:
                f_t = f_t * (cap * ti.rsqrt(ft2))
            d_t = -(f_t / phi + eta_t * v_t) / k_t
    return f_n, f_t, d_t, phi
