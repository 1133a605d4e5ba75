"""Half neighbour lists and the two-pass force gather of the DEM (physics/dem/lists.py and forces.py).

Each pair is listed once, by the bead of lower pid; the partner's share reaches it through the
reverse lists and the partners' inbox. References:
- the lists: brute force over all pairs, |x_i - x_j| < R_i + R_j + margin, owner = lower pid;
- the forces at t = 0 (no tangential history, dt = 0): the spring-dashpot law written out in numpy
  from laws.py's docstring, summed over all overlapping pairs, for a dense polydisperse cluster
  with random linear and angular velocities (relative tolerance 1e-12 of the largest force);
- momentum: the pair forces sum to zero to round-off (1e-12 of the largest force);
- the lists with fast beads: brute force over all pairs with each bead's allowance,
  |x_i - x_j| < R_i + R_j + a_i + a_j;
- determinism: the same beads in another memory order give the same bits, per pid, over 40 steps
  with contact history (each bead sums its pairs in pid order), and so do the narrowest and the
  widest list margin, and the lists with and without fast beads;
- the cells' order (cell_order, also the beads' memory order after a reorder): a bijection onto
  0..n_cells-1 for grids of any shape, row-major when asked, consecutive columns of a 2^k square
  side by side (the Hilbert curve's defining property), and a reorder leaves the beads sorted by it;
- the guards: an own list beyond its capacity, a full pair store and more own contacts than
  history slots set their flags, and the
  run stops with a message that names the limit.
"""
import numpy as np
import pytest

from tests.support import GLASS, TABLE1, scene_from, started_model
from dpib_taichi.errors import RunFailure
from dpib_taichi.physics.dem.cells import cell_indices, cell_order
from dpib_taichi.physics.dem.guards import BIG, F_NEIGHBOURS, F_OVERFLOW
from dpib_taichi.physics.dem.solver import DEM
from dpib_taichi.simulation import Simulation

N = 150
BOX = 0.006


def _cluster(seed=3):
    """N polydisperse beads (d = 0.5 mm +- 5%) on a jittered cubic lattice of pitch 0.95 d around
    the box centre (overlaps up to ~10% of d, 4-6 contacts each), random velocities (0.2 m/s) and
    spins (300 rad/s)."""
    rng = np.random.default_rng(seed)
    r = 0.5 * 5e-4 * (1.0 + 0.05 * rng.uniform(-1, 1, N))
    g = np.stack(np.meshgrid(np.arange(5), np.arange(5), np.arange(6), indexing="ij"), -1).reshape(-1, 3)
    pos = BOX / 2 + 0.95 * 5e-4 * (g - g.mean(axis=0)) + rng.uniform(-1e-5, 1e-5, (N, 3))
    return pos, rng.normal(0, 0.2, (N, 3)), rng.normal(0, 300.0, (N, 3)), r


@pytest.fixture(scope="module")
def model():
    sc = scene_from(dict(size=[BOX] * 3, gravity=[0.0, 0.0, 0.0]), dict(**GLASS, count=N, seed=1),
                    dict(TABLE1), dict(end=0.01))
    return started_model(sc), sc


def _load(m, order):
    """The cluster in memory order `order`, primed, with the widest margin (the margin a fresh
    model starts from: the lists do not depend on what earlier tests adapted it to)."""
    pos, vel, w, r = _cluster()
    m.dem.margin_now = m.dem.margin_range[1]
    m.dem.margin[None] = m.dem.margin_now
    m.dem.load(pos[order], vel[order], w[order], r[order], density=GLASS["density"],
               pid=np.asarray(order, dtype=np.int32))
    m.dem.prime(m.dt)
    m.step_index = 0


def _by_pid(d, field):
    n = d.n[None]
    a = getattr(d, field).to_numpy()[:n]
    out = np.empty_like(a)
    out[d.pid.to_numpy()[:n]] = a
    return out


def test_lists_are_the_brute_force_half_lists(model):
    m, _ = model
    _load(m, np.arange(N))
    d = m.dem
    n = d.n[None]
    x, r, pid = d.x.to_numpy()[:n], d.radius.to_numpy()[:n], d.pid.to_numpy()[:n]
    reach = r[:, None] + r[None, :] + d.margin[None]
    dist = np.linalg.norm(x[:, None] - x[None, :], axis=2)
    own, pair_j, owner = d.own_start.to_numpy(), d.pair_j.to_numpy(), d.pair_owner.to_numpy()
    rev, rs, rn, rpos = d.rev.to_numpy(), d.rev_start.to_numpy(), d.rev_n.to_numpy(), d.rpos.to_numpy()
    total = 0
    for i in range(n):
        want = sorted((j for j in range(n) if pid[j] > pid[i] and dist[i, j] < reach[i, j]), key=lambda j: pid[j])
        assert list(pair_j[own[i]:own[i + 1]]) == want  # the packed own list, in partner-pid order
        assert own[i] == total and all(owner[own[i]:own[i + 1]] == i)
        owners = sorted((j for j in range(n) if pid[j] < pid[i] and dist[i, j] < reach[i, j]), key=lambda j: pid[j])
        ent = rev[rs[i]:rs[i] + rn[i]]
        assert list(owner[ent]) == owners
        for a, e in enumerate(ent):
            assert pair_j[e] == i and rpos[e] == rs[i] + a
        total += own[i + 1] - own[i]
    assert rs[n] == total == own[n] and total > 2 * n  # a lattice cluster: its axis neighbours at least
    assert d.read_flags()[F_NEIGHBOURS] == BIG


def test_forces_at_start_match_the_law_pair_by_pair(model):
    m, sc = model
    _load(m, np.arange(N))
    d = m.dem
    law = sc.derived["law_pp"]
    x, v, w = d.x.to_numpy()[:N], d.v.to_numpy()[:N], d.w.to_numpy()[:N]
    r, mass = d.radius.to_numpy()[:N], d.mass.to_numpy()[:N]
    F, T = np.zeros((N, 3)), np.zeros((N, 3))
    contacts = 0
    for a in range(N):
        for b in range(N):
            if a == b:
                continue
            dv = x[a] - x[b]
            dist = np.linalg.norm(dv)
            delta = r[a] + r[b] - dist
            if delta <= 0.0:
                continue
            contacts += 1
            n = dv / dist
            m_eff = 1.0 / (1.0 / mass[a] + 1.0 / mass[b])
            eta_n = 2.0 * law.c_n * np.sqrt(m_eff * law.k_n)
            eta_t = 2.0 * law.c_t * np.sqrt(2.0 / 7.0 * m_eff * law.k_t)
            v_rel = v[a] - v[b] + np.cross(n, r[a] * w[a] + r[b] * w[b])
            v_n = v_rel @ n
            v_t = v_rel - v_n * n
            f_n = law.k_n * delta - eta_n * v_n
            f_t = -eta_t * v_t  # no tangential displacement yet (t = 0)
            cap = law.friction * abs(f_n)
            if np.linalg.norm(f_t) > cap:
                f_t *= cap / np.linalg.norm(f_t)
            F[a] += f_n * n + f_t
            T[a] += np.cross(-r[a] * n, f_t)
    assert contacts > 2 * N  # most beads touch several others
    got_f, got_t = d.f.to_numpy()[:N], d.t.to_numpy()[:N]
    np.testing.assert_allclose(got_f, F, rtol=0, atol=1e-12 * np.abs(F).max())
    np.testing.assert_allclose(got_t, T, rtol=0, atol=1e-12 * np.abs(T).max())
    assert np.abs(got_f.sum(axis=0)).max() < 1e-12 * np.abs(F).max()


def test_memory_order_does_not_change_the_bits(model):
    m, _ = model
    runs = []
    for order in (np.arange(N), np.random.default_rng(7).permutation(N)):
        _load(m, order)
        held = 0
        for _ in range(40):
            m.step()
            held = max(held, int(m.dem.state()["hist_n"].sum()))  # pairs with tangential history
        d = m.dem
        runs.append({k: _by_pid(d, k) for k in ("x", "v", "w", "f", "t")})
    assert held > N  # contacts with tangential history took part
    for k in runs[0]:
        np.testing.assert_array_equal(runs[0][k], runs[1][k], err_msg=k)


def test_scans_in_two_levels_give_the_same_bits(model, monkeypatch):
    """The exclusive scans (cell starts, list starts) in two levels of blocks, here of 4 and 4
    so that every level has several blocks (the GPU's form, on any arch). Reference: the
    module's model with its arch's scan (one level of 1024 on the CPU); tolerance zero
    (integer sums: the same starts, lists and forces), per pid over 40 steps of the dense
    cluster."""
    from dpib_taichi import model as model_mod
    from dpib_taichi.physics.dem import constants
    m, sc = model
    monkeypatch.setattr(constants, "SCAN_BLOCKS_CPU", (4, 4))
    monkeypatch.setattr(constants, "SCAN_BLOCKS_GPU", (4, 4))
    m2 = model_mod.build(sc)
    assert m2.dem.scan_sizes == (4, 4) != m.dem.scan_sizes
    m2.start()
    runs = []
    for mm in (m, m2):
        _load(mm, np.arange(N))
        for _ in range(40):
            mm.step()
        d = mm.dem
        runs.append({k: _by_pid(d, k) for k in ("x", "v", "w", "f", "t")})
        runs[-1]["own_start"] = d.own_start.to_numpy()[:N + 1]
        nc = int(np.prod(d.grid[None].to_numpy()))
        runs[-1]["cell_start"] = d.cell_start.to_numpy()[:nc + 1]
    assert runs[0]["own_start"][N] > N  # the lists hold pairs: the scan summed something
    for k in runs[0]:
        np.testing.assert_array_equal(runs[0][k], runs[1][k], err_msg=k)


def test_list_margin_does_not_change_the_bits(model):
    """The margin (adapted at each build, DEM.adapt_margin) sets how many pairs are listed and how
    soon the lists are outlived, never which pairs touch: the narrowest and the widest give the
    same bits over 60 steps of the exploding cluster (beads up to ~1 m/s, several rebuilds),
    every bead with the slow allowance (the fast beads' is the next test's)."""
    m, _ = model
    d = m.dem
    lo, hi = d.margin_range
    keep, d.fast_allowance = d.fast_allowance, 0.0
    runs, builds = [], []
    for margin in (lo, hi):
        _load(m, np.arange(N))
        d.margin_range = (margin, margin)
        d.margin_now = margin
        d.margin[None] = margin
        d.rebuild_lists()
        b0 = d.builds
        for _ in range(60):
            m.step()
        builds.append(d.builds - b0)
        runs.append({k: _by_pid(d, k) for k in ("x", "v", "w", "f", "t")})
    d.margin_range = (lo, hi)
    d.fast_allowance = keep
    assert builds[0] > builds[1] >= 1  # the narrow lists were rebuilt more often
    for k in runs[0]:
        np.testing.assert_array_equal(runs[0][k], runs[1][k], err_msg=k)


def _fast_and_slow(m, pushed=False):
    """The cluster spread to a pitch of 1.4 d (no contacts), every other bead (by pid) moving
    at 5 times the speed that calls it fast (FAST_STEPS dt |v| > the slow allowance), the others
    at rest; the widest slow margin. pushed: every fourth bead at rest (pid 1, 5, 9, ...) is
    given a force that calls it fast by its acceleration alone (|F|/m tau^2 / 2 = 5 times the
    slow allowance, tau = FAST_STEPS dt). Returns the positions, radii and allowances."""
    from dpib_taichi.physics.dem.constants import FAST_STEPS
    d = m.dem
    pos, _, _, r = _cluster()
    pos = BOX / 2 + (pos - BOX / 2) * (1.4 / 0.95)
    d.margin_now = d.margin_range[1]
    d.margin[None] = d.margin_now
    a_slow = 0.5 * d.margin_now
    speed = 5.0 * a_slow / (FAST_STEPS * m.dt)
    vel = np.zeros((N, 3))
    vel[::2] = speed * np.random.default_rng(5).normal(size=(N // 2, 3)) / np.sqrt(3.0)
    vel[::2] *= speed / np.linalg.norm(vel[::2], axis=1)[:, None]
    d.load(pos, vel, np.zeros((N, 3)), r, density=GLASS["density"], pid=np.arange(N, dtype=np.int32))
    d.prime(m.dt)
    m.step_index = 0
    fast = np.arange(N) % 2 == 0
    if pushed:
        tau = FAST_STEPS * m.dt
        f = d.f.to_numpy()
        mass = d.mass.to_numpy()[:N]
        up = np.arange(N) % 4 == 1
        f[:N][up] = [0.0, 0.0, 1.0] * (10.0 * a_slow * mass[up] / tau ** 2)[:, None]
        d.f.from_numpy(f)
        fast |= up
    return pos, r, np.where(fast, d.fast_allowance, a_slow)


def test_fast_beads_lists_are_the_brute_force_lists(model):
    """A bead that would move its slow allowance (half the margin) within FAST_STEPS steps gets
    the fast allowance (FAST_ALLOWANCE d_min): the lists hold exactly the pairs with
    |x_i - x_j| < R_i + R_j + a_i + a_j (brute force over all pairs, the allowances computed
    here from the speeds and forces), including pairs of two fast beads two binning cells
    apart along an axis, which the 27 cells around the owner's do not reach."""
    m, _ = model
    d = m.dem
    pos, r, allow = _fast_and_slow(m, pushed=True)
    d.rebuild_lists(m.dt)
    n = d.n[None]
    np.testing.assert_array_equal(d.allow.to_numpy()[:n], allow)
    assert d.fast_allowance > 0.5 * d.margin_now
    dist = np.linalg.norm(pos[:, None] - pos[None, :], axis=2)
    reach = r[:, None] + r[None, :] + allow[:, None] + allow[None, :]
    own, pair_j = d.own_start.to_numpy(), d.pair_j.to_numpy()
    h = BOX / d.grid[None].to_numpy()
    far = 0
    for i in range(n):
        want = [j for j in range(i + 1, n) if dist[i, j] < reach[i, j]]
        got = list(pair_j[own[i]:own[i + 1]])
        assert got == want, i
        far += sum(int(np.abs(np.floor(pos[i] / h) - np.floor(pos[j] / h)).max() >= 2) for j in got)
    assert far > 0  # pairs beyond the 27 cells around the owner's were found
    fast_pairs = sum(1 for i in range(0, n, 2) for j in range(i + 2, n, 2) if dist[i, j] < reach[i, j])
    slow_reach = r[:, None] + r[None, :] + d.margin_now
    assert fast_pairs > np.triu(dist < slow_reach, 1)[::2, ::2].sum()  # the fast beads reach farther


def test_fast_beads_do_not_change_the_bits(model):
    """The fast beads' allowance changes which pairs are listed and when the lists are rebuilt,
    never which pairs touch: with and without it, in fused steps (DEM.advance, the drift inside
    the force kernel), and with lists built afresh at every step (the reference: no rule
    decides when), the same bits over 80 steps of the spread cluster of _fast_and_slow, whose
    fast beads run into the others (new contacts)."""
    from dpib_taichi.physics.dem.constants import REBUILD_ASKED
    m, _ = model
    d = m.dem
    keep = d.fast_allowance
    runs, fast, builds = [], [], []
    for a_fast, how in ((keep, "step"), (0.0, "step"), (keep, "every"), (keep, "fused")):
        _fast_and_slow(m)
        d.fast_allowance = a_fast
        seen, b0, held = 0, d.builds, 0
        for _ in range(80 if how != "fused" else 8):
            if how == "every":
                d.rebuild[None] = REBUILD_ASKED
            b = d.builds
            if how == "fused":
                d.advance(m.dt, 10)  # (the drift inside the force kernel tests the allowances)
            else:
                m.step()
            if d.builds > b:
                seen += int((d.allow.to_numpy()[:N] > 0.5 * d.margin_now).sum())
        held = int(d.state()["hist_n"].sum())  # pairs in contact (with tangential history)
        fast.append(seen)
        builds.append(d.builds - b0)
        runs.append({k: _by_pid(d, k) for k in ("x", "v", "w", "f", "t")})
    d.fast_allowance = keep
    assert fast[0] > 0 == fast[1] and fast[3] > 0 and builds[2] == 80 > builds[0] and held > 10
    for k in runs[0]:
        np.testing.assert_array_equal(runs[2][k], runs[0][k], err_msg=k)
        np.testing.assert_array_equal(runs[3][k], runs[0][k], err_msg=k)
    for k in runs[0]:
        np.testing.assert_array_equal(runs[0][k], runs[1][k], err_msg=k)


def test_no_fast_beads_with_wide_sizes_or_a_periodic_axis(model):
    """The fast allowance (FAST_ALLOWANCE d_min) is given only where a row can hold it:
    d_max <= FAST_SIZES d_min, and no periodic axis (a wrapped search visits three cells)."""
    from dpib_taichi.physics.dem.constants import FAST_ALLOWANCE, FAST_SIZES
    m, _ = model
    law_pp, law_pw = m.scene.derived["law_pp"], m.scene.derived["law_pw"]
    walls = ["x-", "x+", "y-", "y+", "z-"]
    d = DEM(64, 4096, 16)
    for d_min, fast in ((1e-3, True), (1.01e-3 / FAST_SIZES, True), (0.99e-3 / FAST_SIZES, False)):
        d.configure([BOX] * 3, walls, [0.0, 0.0, 0.0], law_pp, law_pw, 1e-3, d_min=d_min)
        assert d.fast_allowance == (FAST_ALLOWANCE * d_min if fast else 0.0)
    p = DEM(64, 4096, 16, periodic=True)
    p.configure([BOX] * 3, ["z-"], [0.0, 0.0, 0.0], law_pp, law_pw, 1e-3, periodic=("x",))
    assert p.fast_allowance == 0.0


def test_list_and_pair_store_overflow_stop_the_run(model):
    m, _ = model
    d = m.dem
    # 40 beads within reach of each other: the lowest pid owns 39 > 32 pairs
    rng = np.random.default_rng(2)
    k = 40
    pos = BOX / 2 + rng.uniform(-5e-5, 5e-5, (k, 3))
    z = np.zeros((k, 3))
    d.load(pos, z, z, np.full(k, 2.5e-4), density=GLASS["density"])
    d.clear_flags()
    d.rebuild_lists()
    assert d.read_flags()[F_NEIGHBOURS] == 0
    sim = Simulation(m, writer=None, quiet=True)
    with pytest.raises(RunFailure, match="has more than 32 beads within reach"):
        sim.guard()
    # a DEM with wide own lists but a pair store of 16 per bead: 60 beads, 1770 pairs > 64 * 16
    small = DEM(64, 4096, 16, neighbours=64)
    small.configure([BOX] * 3, ["x-", "x+", "y-", "y+", "z-"], [0.0, 0.0, 0.0], m.scene.derived["law_pp"],
                    m.scene.derived["law_pw"], 5e-4)
    k = 60
    pos = BOX / 2 + rng.uniform(-5e-5, 5e-5, (k, 3))
    z = np.zeros((k, 3))
    small.load(pos, z, z, np.full(k, 2.5e-4), density=GLASS["density"])
    small.rebuild_lists()
    assert small.read_flags()[F_NEIGHBOURS] == -1
    m.dem = small
    with pytest.raises(RunFailure, match="more than 1024 listed pairs"):
        Simulation(m, writer=None, quiet=True).guard()
    m.dem = d


def test_more_contacts_than_history_slots_stop_the_run(model):
    """A bead that owns more contacts than its history slots (contact.slots) would lose a
    contact's tangential history at the next list build: the force pass flags it and the run
    stops with a message that names the limit (never a silent loss)."""
    m, _ = model
    d = m.dem
    few = DEM(64, 4096, 4)  # 4 slots
    few.configure([BOX] * 3, ["x-", "x+", "y-", "y+", "z-"], [0.0, 0.0, 0.0], m.scene.derived["law_pp"],
                  m.scene.derived["law_pw"], 5e-4)
    # bead 0 (lowest pid, the owner of every pair) overlapped by six beads along +-x, +-y, +-z
    # at 0.95 d; the six do not touch each other (>= 1.34 d apart)
    e = np.vstack([np.eye(3), -np.eye(3)])
    pos = BOX / 2 + np.vstack([np.zeros((1, 3)), 0.95 * 5e-4 * e])
    z = np.zeros((7, 3))
    few.load(pos, z, z, np.full(7, 2.5e-4), density=GLASS["density"])
    few.clear_flags()
    few.prime(m.dt)
    assert few.read_flags()[F_OVERFLOW] == 0  # pid 0
    m.dem = few
    try:
        with pytest.raises(RunFailure, match="contact-history overflow: .* has more than 4 contacts"):
            Simulation(m, writer=None, quiet=True).guard()
    finally:
        m.dem = d
    # four beads around it: as many contacts as slots, no flag
    pos4 = pos[:5]
    few.load(pos4, z[:5], z[:5], np.full(5, 2.5e-4), density=GLASS["density"])
    few.clear_flags()
    few.prime(m.dt)
    assert few.read_flags()[F_OVERFLOW] == BIG


def test_fused_steps_give_the_bits_of_single_steps(model):
    """Model.advance(k) (DEM.advance: each step's first half kick and drift taken by the previous
    step's force kernel) against k calls of Model.step(): the same bits, over 40 steps of the
    exploding cluster with contact history, list builds and reorders every 7 steps."""
    m, _ = model
    r0 = m.reorder_steps
    m.reorder_steps = 7
    try:
        runs, builds = [], []
        for fused in (False, True):
            _load(m, np.arange(N))
            b0 = m.dem.builds
            if fused:
                m.advance(17)
                m.advance(23)
            else:
                for _ in range(40):
                    m.step()
            assert m.step_index == 40
            builds.append(m.dem.builds - b0)
            runs.append({k: _by_pid(m.dem, k) for k in ("x", "v", "w", "f", "t", "vp", "wp")})
    finally:
        m.reorder_steps = r0
    assert builds[0] == builds[1] >= 5  # (the reorders at steps 7, 14, ..., 35 force a build each)
    for k in runs[0]:
        np.testing.assert_array_equal(runs[0][k], runs[1][k], err_msg=k)


@pytest.mark.parametrize("grid", [(28, 28, 28), (30, 30, 60), (5, 3, 2), (2, 1, 5), (1, 1, 1), (7, 16, 9)])
def test_cell_order_is_a_bijection(grid):
    cc = np.stack(np.meshgrid(*[np.arange(g) for g in grid], indexing="ij"), -1).reshape(-1, 3)
    for order in (cell_order(grid), cell_order(grid, curve=False), cell_order(grid, fast=0, curve=False)):
        c = cell_indices(grid, cc, order)
        assert np.array_equal(np.sort(c), np.arange(int(np.prod(grid))))
    # row-major when asked: x fastest, z slowest
    c = cell_indices(grid, cc, cell_order(grid, fast=0, curve=False))
    assert np.array_equal(c, (cc[:, 2] * grid[1] + cc[:, 1]) * grid[0] + cc[:, 0])


def test_cell_order_columns_follow_a_hilbert_curve():
    """On a 16 x 16 x 4 grid (columns along z, the axis of fewest cells) consecutive columns are
    side by side: each step along the curve moves one cell in x or in y."""
    grid = (16, 16, 4)
    col_stride, fast, rank = cell_order(grid)
    assert fast == 2
    q = np.empty(256, int)
    q[rank] = np.arange(256)  # the column at each position along the curve
    xy = np.stack([q % 16, q // 16], -1)
    assert np.all(np.abs(np.diff(xy, axis=0)).sum(axis=1) == 1)


def test_reorder_sorts_the_beads_by_cell_order(model):
    m, _ = model
    _load(m, np.random.default_rng(5).permutation(N))
    d = m.dem
    d.reorder()
    n = d.n[None]
    grid = np.asarray(d.grid_shape)
    cc = np.clip(np.floor(d.x.to_numpy()[:n] * d.inv_h[None].to_numpy()).astype(int), 0, grid - 1)
    c = cell_indices(tuple(grid), cc)
    assert np.all(np.diff(c) >= 0)
    # and each cell's beads in pid order
    pid = d.pid.to_numpy()[:n]
    same = np.diff(c) == 0
    assert np.all(np.diff(pid)[same] > 0)
