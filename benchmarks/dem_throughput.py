"""DEM throughput: a settled bed, particle-steps per second, compile seconds, peak memory; LAMMPS alongside.

    python -m benchmarks.dem_throughput [--beads 32768] [--arch cpu|cuda] [--threads N]
                                        [--precision f64|mixed|f32]
                                        [--steps 2000] [--no-lammps] [--lammps-np 2]
                                        [--cache cold|warm] [--repeat 3] [--out DIR] [--quick]

The bed: N beads of 0.5 mm (Gaussian sigma 0.02 mm, truncated at
3 sigma, seed 2), 2500 kg/m^3, in a box with a 2 x 2 cm footprint (the
paper's 6 x 6 cm for N > 131,072, scaled by sqrt(N / 2.16e6)), walls on all
faces but the top; k_n = 100 N/m, e_n = 0.97, e_t = 0.33, mu = 0.1 (k_t and
the damping derived as in dpib_taichi.scene.derived), dt = 2e-6 s.

It is not settled from a pour (that takes too long on 2 cores). Instead:
  1. close-packed triangular layers, in-plane pitch a = d_max + 2 j (no
     in-plane overlaps, j = 0.01 d jitter), stacked A-B-C; each bead is
     placed at the height where it just touches the highest bead of the
     layer below that it can reach (vectorised numpy, one pass per layer);
     the top layer is a seeded random subset;
  2. our DEM relaxes it under gravity, untimed: --relax steps (8000) with a
     damped law (--relax-e-n, 0.3; velocities zeroed every --quench steps
     when that is set, default never);
  3. the state (position, velocity, angular velocity, diameter) goes to
     benchmarks/.cache/bed_<N>_<footprint>mm_v1.npz and the SAME state is fed to
     our code and to LAMMPS (contact histories start empty in both).
Steps 1-2 run in a child process, so the benchmark process itself starts
cold (compile time, peak memory).

Ours: build, load, prime, --warmup steps, then --steps timed steps (Model.advance, the
fused stepping `dpib run` uses between outputs) with
time.perf_counter around the loop and a device sync after it; --repeat times
(each from the same bed), alternating with LAMMPS's runs so that both share
the machine's slow and fast minutes; the fastest run of each code gives the
ratio, and every run's time is reported (min / median / max). Reported:
particle-steps/s = N * steps / seconds; compile s = (load + prime + first step + a
reorder and the step after it) on a cold start minus the same done warm; with --cache cold (default) the
offline cache is a fresh empty directory, so that is a full compile; peak
memory = getrusage max RSS (host) and, on CUDA, the bytes of the DEM's
Taichi fields plus nvidia-smi's figure for this process when available.
A split: --split-steps more steps with a sync after each kernel
(kick_drift, list rebuilds, forces with the second half kick), ms per step for each.

LAMMPS (when `lmp` is on PATH and not --no-lammps): the same bed written as
a data file, benchmarks/lammps/in.bed (pair gran/hooke/history, wall/gran
hooke/history on the five walls, nve/sphere, gravity), `mpirun -np 2 lmp`
with run --steps; "Loop time of X on P procs for S steps with N atoms"
gives particle-steps/s, and the ratio ours/LAMMPS is printed. LAMMPS comes
from the distribution's package (Debian: `apt-get install lammps`, which
brings `lmp` and Open MPI's `mpirun`).

Output: the section "<arch>, <N> beads" (", <precision>" added when not f64) of the results page DIR/dem_throughput.md
and the raw figures in DIR/dem_throughput_<arch>_<N>[_<precision>].json (DIR: --out, default
benchmarks/results, or benchmarks/results/quick with --quick: 4,096 beads, a short
relaxation and 200 timed steps, to check the script).
"""
import argparse
import json
import math
import os
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

from benchmarks import harness

HERE = str(harness.HERE)
ROOT = str(harness.ROOT)

D_MEAN, D_STD, RHO = 5.0e-4, 2.0e-5, 2500.0
K_N, E_N, E_T, MU = 100.0, 0.97, 0.33, 0.1
DT = 2.0e-6
SEED = 2
JITTER = 0.01  # horizontal jitter amplitude, fraction of d_mean
CACHE_VERSION = 1


# ------------------------------------------------------------------ bed geometry (numpy only)
def default_footprint(n: int) -> float:
    if n <= 131_072:
        return 0.02
    return round(0.06 * math.sqrt(n / 2.16e6), 3)


def truncated_gaussian(n, mean, std, rng):
    out = np.empty(0)
    while out.size < n:
        d = rng.normal(mean, std, size=2 * (n - out.size) + 16)
        out = np.concatenate([out, d[np.abs(d - mean) <= 3.0 * std]])
    return out[:n]


def _layer_sites(L, a, margin, k, rng, jit):
    """Triangular lattice sites of layer k (A-B-C shift) inside [margin, L - margin]^2, jittered."""
    dy = a * math.sqrt(3.0) / 2.0
    sx, sy = (k % 3) * a / 2.0, (k % 3) * a * math.sqrt(3.0) / 6.0
    nj = int((L - 2 * margin) / dy) + 3
    ni = int((L - 2 * margin) / a) + 3
    j, i = np.meshgrid(np.arange(-1, nj), np.arange(-1, ni), indexing="ij")
    x = margin + i * a + (j % 2) * a / 2.0 + sx
    y = margin + j * dy + sy
    x, y = x.ravel(), y.ravel()
    keep = (x >= margin) & (x <= L - margin) & (y >= margin) & (y <= L - margin)
    xy = np.stack([x[keep], y[keep]], axis=1)
    xy += rng.uniform(-jit, jit, size=xy.shape)
    return np.clip(xy, margin - jit, L - margin + jit)


def _layer_hash(prev_xy, cell):
    ci = np.floor(prev_xy / cell).astype(np.int64)
    ncx, ncy = int(ci[:, 0].max()) + 3, int(ci[:, 1].max()) + 3
    key = (ci[:, 1] + 1) * ncx + (ci[:, 0] + 1)
    order = np.argsort(key, kind="stable")
    ks = key[order]
    start = np.searchsorted(ks, np.arange(ncx * ncy))
    rank = np.arange(ks.size) - start[ks]
    tab = np.full((ncx * ncy, int(rank.max()) + 1), -1, dtype=np.int64)
    tab[ks, rank] = order
    return tab, ncx, ncy


def _candidates(tab, ncx, ncy, xy, cell):
    """Indices of the layer-below beads in the 3 x 3 cells around each site, -1 padded: (M, 9 K)."""
    cn = np.floor(xy / cell).astype(np.int64) + 1
    out = []
    for ox in (-1, 0, 1):
        for oy in (-1, 0, 1):
            cx = np.clip(cn[:, 0] + ox, 0, ncx - 1)
            cy = np.clip(cn[:, 1] + oy, 0, ncy - 1)
            out.append(tab[cy * ncx + cx])
    return np.concatenate(out, axis=1)


def _place_layer(prev, xy, r):
    """Heights for a layer of beads of radii r at sites xy over the layer prev = (centres, radii).

    Each bead sits straight above its site, touching the highest bead below
    that it can reach (no overlap with any of them; in-plane neighbours are at
    least d_max apart by the pitch).
    """
    p_pos, p_r = prev
    cell = 2.0 * float(max(p_r.max(), r.max())) * 1.0001
    tab, ncx, ncy = _layer_hash(p_pos[:, :2], cell)
    cand = _candidates(tab, ncx, ncy, xy, cell)
    ok = cand >= 0
    c = np.where(ok, cand, 0)
    P = p_pos[c]  # (M, C, 3)
    s = r[:, None] + p_r[c]
    rho2 = ((xy[:, None, :] - P[:, :, :2]) ** 2).sum(axis=2)
    reach = ok & (rho2 < s * s)
    h = np.where(reach, P[:, :, 2] + np.sqrt(np.maximum(s * s - rho2, 0.0)), -np.inf)
    z = h.max(axis=1)
    z = np.where(np.isfinite(z), z, p_pos[:, 2].max())
    return np.concatenate([xy, z[:, None] + 1e-10], axis=1)


def make_bed(n: int, footprint: float, seed: int = SEED):
    """Diameters and positions of the pre-relaxation lattice bed, plus the box."""
    rng = np.random.default_rng(seed)
    diam = truncated_gaussian(n, D_MEAN, D_STD, rng)
    d_max = D_MEAN + 3.0 * D_STD
    jit = JITTER * D_MEAN
    a = d_max + 2.0 * jit
    margin = 0.5 * d_max + jit
    L = footprint
    ps, rs = [], []
    placed = 0
    k = 0
    prev = None
    while placed < n:
        xy = _layer_sites(L, a, margin, k, rng, jit)
        m = xy.shape[0]
        if m == 0:
            raise ValueError(f"footprint {L} m holds no bead")
        if placed + m > n:  # top layer: a seeded random subset
            pick = np.sort(rng.choice(m, n - placed, replace=False))
            xy = xy[pick]
            m = xy.shape[0]
        r = 0.5 * diam[placed:placed + m]
        if prev is None:
            p = np.concatenate([xy, r[:, None]], axis=1)
        else:
            p = _place_layer(prev, xy, r)
        ps.append(p)
        rs.append(r)
        prev = (p, r)
        placed += m
        k += 1
    pos = np.concatenate(ps)
    top = float((pos[:, 2] + 0.5 * diam).max())
    height = max(0.02, math.ceil(1.65 * top / 0.01) * 0.01)
    return pos, diam, (L, L, height), k


def pairs_within(pos, r, box, margin=0.0):
    """All bead pairs (i, j), i < j, with |x_i - x_j| < r_i + r_j + margin: arrays (i, j) (cell grid,
    numpy only)."""
    n = pos.shape[0]
    cell = (2.0 * float(r.max()) + margin) * 1.0001
    g = np.maximum(1, (np.asarray(box) / cell).astype(np.int64))
    c = np.minimum((pos / cell).astype(np.int64), g - 1)
    key = (c[:, 2] * g[1] + c[:, 1]) * g[0] + c[:, 0]
    order = np.argsort(key, kind="stable")
    ks = key[order]
    start = np.searchsorted(ks, np.arange(int(np.prod(g))))
    rank = np.arange(n) - start[ks]
    K = int(rank.max()) + 1
    tab = np.full((int(np.prod(g)), K), -1, dtype=np.int64)
    tab[ks, rank] = order
    out_i, out_j = [], []
    chunk = 262_144
    for lo in range(0, n, chunk):
        idx = np.arange(lo, min(n, lo + chunk))
        ci = c[idx]
        for oz in (-1, 0, 1):
            for oy in (-1, 0, 1):
                for ox in (-1, 0, 1):
                    q = ci + np.array([ox, oy, oz])
                    inside = np.all((q >= 0) & (q < g), axis=1)
                    qk = (np.clip(q[:, 2], 0, g[2] - 1) * g[1] + np.clip(q[:, 1], 0, g[1] - 1)) * g[0] \
                        + np.clip(q[:, 0], 0, g[0] - 1)
                    cand = tab[qk]
                    ok = (cand > idx[:, None]) & inside[:, None]
                    j = np.where(ok, cand, 0)
                    d2 = ((pos[idx][:, None, :] - pos[j]) ** 2).sum(axis=2)
                    s = r[idx][:, None] + r[j] + margin
                    hit = ok & (d2 < s * s)
                    ii, kk = np.nonzero(hit)
                    out_i.append(idx[ii])
                    out_j.append(j[ii, kk])
    return np.concatenate(out_i), np.concatenate(out_j)


def count_contacts(pos, diam, box):
    """Bead-bead pairs with overlap > 0 and beads touching a wall (cell grid, numpy only)."""
    n = pos.shape[0]
    r = 0.5 * diam
    pi, pj = pairs_within(pos, r, box)
    pairs = int(pi.size)
    per_bead = np.bincount(pi, minlength=n) + np.bincount(pj, minlength=n)
    lo_ = pos - r[:, None]
    hi_ = np.asarray(box) - pos - r[:, None]
    wall = (lo_ < 0).sum(axis=1) + (hi_[:, :2] < 0).sum(axis=1)  # five walls, top open
    return dict(pairs=pairs, per_bead=2.0 * pairs / n, wall_per_bead=float(wall.mean()),
                rattlers=float((per_bead + wall == 0).mean()))


# ------------------------------------------------------------------ our model
def scene_dict(box):
    return {"name": "dem_throughput",
            "domain": {"size": list(box), "walls": ["x-", "x+", "y-", "y+", "z-"], "gravity": [0.0, 0.0, -9.81]},
            "particles": {"count": 1, "diameter": D_MEAN, "diameter_std": D_STD, "density": RHO, "seed": SEED},
            "contact": {"k_n": K_N, "e_n": E_N, "e_t": E_T, "friction": MU},
            "time": {"end": 1.0, "dem_dt": DT}}


def bed_path(beads, footprint=None):
    """The cached bed of `beads` beads (footprint: box side, m; default_footprint when None)."""
    footprint = default_footprint(beads) if footprint is None else footprint
    return os.path.join(harness.CACHE, f"bed_{beads}_{footprint * 1e3:g}mm_v{CACHE_VERSION}.npz")


def bench_scene(box):
    """The benchmark's validated scene for a box (no beads placed: they come from the bed)."""
    from dpib_taichi.validation import scene_from
    return scene_from(scene_dict([float(v) for v in box]), place=False)


def build_model(n, box):
    """Model around a DEM of capacity n (the scene's count is a placeholder: beads come from load())."""
    from dpib_taichi.model import Model
    from dpib_taichi.physics.dem.solver import DEM
    scene = bench_scene(box)
    dem = DEM(n, int(np.prod(scene.derived["cells"])), scene.data["contact"]["slots"])
    return Model(scene, dem), scene


sync = harness.sync


def load_state(m, st):
    m.dem.load(st["position"], st["velocity"], st["angular_velocity"], 0.5 * st["diameter"], density=RHO)
    m.dem.prime(m.dt)
    m.step_index = 0


def start_up(m, st):
    """load, prime, one step, and a reorder with the step after it: every kernel of a timed run
    compiled before it (the first timed run had compiled reorder's inside)."""
    load_state(m, st)
    m.step()
    if hasattr(m.dem, "reorder"):
        m.dem.reorder()
        m.step()
    m.dem.n[None]


def check_flags(m, where):
    from dpib_taichi.physics.dem.guards import BIG
    fl = m.dem.read_flags()
    names = ("slot overflow", "overlap", "NaN", "escape", "neighbour-list or pair-store overflow")
    bad = [f"{names[k]} (pid {fl[k]})" for k in range(5) if fl[k] != BIG]
    if bad:
        raise SystemExit(f"{where}: guard tripped: {', '.join(bad)}")


def set_law(m, scene, e_n):
    """Re-configure the DEM with the scene's contact law but restitution e_n (bead-bead and wall)."""
    from dpib_taichi.scene.derived import ContactLaw
    d, dd = scene.data, scene.derived
    law = ContactLaw(dd["law_pp"].k_n, dd["law_pp"].k_t, e_n, dd["law_pp"].e_t, dd["law_pp"].friction)
    m.dem.configure(d["domain"]["size"], d["domain"]["walls"], d["domain"]["gravity"], law, law, dd["d_max"],
                    d_min=dd["d_min"], fixed=False, overlap_limit=d["contact"]["max_overlap"])


def prepare(a):
    """Child process: lattice bed -> relaxation under gravity -> npz cache."""
    harness.init(a.arch, "f64", a.threads)
    t0 = time.perf_counter()
    pos, diam, box, layers = make_bed(a.beads, a.footprint)
    t_gen = time.perf_counter() - t0
    print(f"lattice bed: {a.beads} beads, {layers} layers, box {box} m, generated in {t_gen:.2f} s", flush=True)
    m, scene = build_model(a.beads, box)
    set_law(m, scene, a.relax_e_n)  # a dissipative law for the relaxation only
    zero = np.zeros_like(pos)
    load_state(m, dict(position=pos, velocity=zero, angular_velocity=zero, diameter=diam))
    t0 = time.perf_counter()
    for s in range(1, a.relax + 1):
        m.step()
        if a.quench and s % a.quench == 0 and s <= a.relax - a.quench:
            m.dem.v.fill(0.0)
            m.dem.w.fill(0.0)
        if s % 1000 == 0 or s == a.relax:
            sums = m.dem.read_sums()
            print(f"  relax step {s}: KE {sums['kinetic_energy']:.3e} J, max overlap "
                  f"{m.dem.max_overlap[None]:.2e} d, {time.perf_counter() - t0:.1f} s", flush=True)
    check_flags(m, "relaxation")
    st = m.dem.arrays(by_pid=True)
    m.dem.sync_history()  # the slots up to date with the lists' history
    tmp = a.bed + ".part.npz"  # written whole, then renamed: a run stopped while saving leaves no bed
    np.savez(tmp, position=st["position"], velocity=st["velocity"], angular_velocity=st["angular_velocity"],
             diameter=2.0 * st["radius"], box=np.asarray(box), relax_steps=a.relax, quench=a.quench, relax_e_n=a.relax_e_n,
             layers=layers, seed=SEED, version=CACHE_VERSION,
             hist_mean=float(m.dem.hist_n.to_numpy()[:a.beads].mean()))
    os.replace(tmp, a.bed)
    print(f"saved {a.bed}", flush=True)


def field_bytes(dem):
    import taichi as ti
    total = 0
    for f in vars(dem).values():
        if isinstance(f, (ti.ScalarField, ti.MatrixField)):
            n = int(np.prod(f.shape)) if f.shape else 1
            comp = f.n * f.m if isinstance(f, ti.MatrixField) else 1
            total += n * comp * np.dtype(ti.lang.util.to_numpy_type(f.dtype)).itemsize
    return total


def gpu_process_mib():
    if shutil.which("nvidia-smi") is None:
        return None
    try:
        out = subprocess.run(["nvidia-smi", "--query-compute-apps=pid,used_memory", "--format=csv,noheader,nounits"],
                             capture_output=True, text=True, timeout=20, check=False).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    for line in out.splitlines():
        parts = [p.strip() for p in line.split(",")]
        if len(parts) == 2 and parts[0] == str(os.getpid()):
            try:
                return float(parts[1])
            except ValueError:  # "[N/A]", "[Insufficient Permissions]"
                return None
    return None


def run_ours(a, st, between=None):
    """Our timed runs: --repeat times (load, --warmup steps, --steps timed steps), each from the
    same bed; between(r, scene) runs after timed run r (LAMMPS's run r, so the two alternate and share
    the machine's slow and fast minutes). Reported: the fastest run (and every run's seconds)."""
    arch_used = harness.init(a.arch, a.precision, a.threads)  # (the bed is prepared in f64)
    n = st["diameter"].shape[0]
    box = tuple(float(v) for v in st["box"])
    m, scene = build_model(n, box)
    d = m.dem
    t0 = time.perf_counter()
    start_up(m, st)
    first = time.perf_counter() - t0
    walls, timed_builds = [], 0
    for r in range(a.repeat):
        load_state(m, st)  # every run from the bed as loaded (memory order, step 0)
        m.step()
        for _ in range(a.warmup):
            m.step()
        sync()
        builds0 = getattr(d, "builds", 0)
        t0 = time.perf_counter()
        if hasattr(m, "advance"):
            m.advance(a.steps)  # as dpib run steps between outputs (Simulation._run)
        else:
            for _ in range(a.steps):
                m.step()
        d.n[None]
        sync()
        walls.append(time.perf_counter() - t0)
        timed_builds = getattr(d, "builds", 0) - builds0
        check_flags(m, "timed run")
        if between is not None:
            between(r, scene)
    wall = min(walls)
    if hasattr(d, "sync_history"):
        d.sync_history()  # the slots up to date with the lists' history
    hist_mean = float(d.hist_n.to_numpy()[:n].mean())
    max_overlap = float(d.max_overlap[None])
    # split: a sync after each kernel, in DEM.step's order. With a Verlet list (DEM.rebuild_lists)
    # the binning and list build run only when kick_drift flags a rebuild; without, bin runs every step.
    has_lists = hasattr(d, "rebuild_lists")
    split = dict(kick_drift=0.0, rebuild_lists=0.0, forces=0.0, reorder=0.0) if has_lists \
        else dict(kick_drift=0.0, bin=0.0, forces=0.0, reorder=0.0)
    rebuilds = 0
    ks = max(1, a.split_steps)
    for s in range(ks):
        if m.reorder_steps and m.step_index % m.reorder_steps == 0:
            t1 = time.perf_counter()
            d.reorder()
            sync()
            split["reorder"] += time.perf_counter() - t1
        t1 = time.perf_counter()
        d.kick_drift(m.dt)
        sync()
        split["kick_drift"] += time.perf_counter() - t1
        t1 = time.perf_counter()
        if has_lists:
            b = d.builds
            d._lists_for_step(m.dt)  # (DEM.advance's: the rebuild test, the margin, the build)
            rebuilds += d.builds - b
            sync()
            split["rebuild_lists"] += time.perf_counter() - t1
        else:
            d.bin()
            sync()
            split["bin"] += time.perf_counter() - t1
        for name, call in (("forces", lambda: d.forces(m.dt, 1)),):  # forces() takes the second half kick
            t1 = time.perf_counter()
            call()
            sync()
            split[name] += time.perf_counter() - t1
        m.step_index += 1
    split = {k: 1e3 * v / ks for k, v in split.items()}
    # the same start-up work, warm: compile = first - warm
    t0 = time.perf_counter()
    start_up(m, st)
    warm_first = time.perf_counter() - t0
    out = dict(code="dpib_taichi", arch=arch_used, threads=a.threads, beads=n, steps=a.steps, seconds=wall,
               seconds_each=walls,
               psps=n * a.steps / wall, ms_per_step=1e3 * wall / a.steps, compile_s=first - warm_first,
               first_s=first, cache=a.cache, peak_rss_mib=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
               field_mib=field_bytes(d) / 2**20, hist_contacts_per_bead=hist_mean, max_overlap=max_overlap,
               split_ms=split, split_steps=ks, split_rebuilds=rebuilds, timed_rebuilds=timed_builds, reorder_steps=m.reorder_steps, grid=list(d.grid_shape))
    if arch_used not in ("x64", "arm64"):
        out["gpu_process_mib"] = gpu_process_mib()
    return out, scene


# ------------------------------------------------------------------ LAMMPS
def lammps_params(scene):
    """gran/hooke/history parameters: gamma = eta / m_eff at the mean pair (bead-bead) and mean bead (wall)."""
    dd = scene.derived
    law = dd["law_pp"]
    m_mean = RHO * math.pi / 6.0 * D_MEAN ** 3
    m_pp, m_pw = m_mean / 2.0, m_mean
    return dict(kn=law.k_n, kt=law.k_t, gn=law.eta_n(m_pp) / m_pp, gt=law.eta_t(m_pp) / m_pp,
                gnw=law.eta_n(m_pw) / m_pw, gtw=law.eta_t(m_pw) / m_pw, mu=law.friction)


def write_data(path, st):
    pos, vel, om, diam = st["position"], st["velocity"], st["angular_velocity"], st["diameter"]
    n = diam.shape[0]
    box = st["box"]
    ids = np.arange(1, n + 1)
    with open(path, "w") as fh:
        fh.write(f"dpib_taichi dem_throughput bed, {n} beads (SI)\n\n{n} atoms\n1 atom types\n\n")
        fh.writelines(f"0.0 {box[k]:.17g} {ax}lo {ax}hi\n" for k, ax in enumerate("xyz"))
        fh.write("\nAtoms # sphere\n\n")
        np.savetxt(fh, np.column_stack([ids, np.ones(n), diam, np.full(n, RHO), pos]),
                   fmt=["%d", "%d", "%.17g", "%.17g", "%.17g", "%.17g", "%.17g"])
        fh.write("\nVelocities\n\n")
        np.savetxt(fh, np.column_stack([ids, vel, om]), fmt=["%d"] + ["%.17g"] * 6)


def lammps_command(lmp, st, scene, workdir, steps, log):
    """lmp's arguments for the bed st (written to workdir as a data file) and `steps` steps of
    benchmarks/lammps/in.bed, logging to log; the caller puts mpirun (or a tool) in front."""
    data = os.path.join(workdir, f"bed_{st['diameter'].shape[0]}.data")
    write_data(data, st)
    p = lammps_params(scene)
    box = st["box"]
    var = dict(data=data, kn=p["kn"], kt=p["kt"], gn=p["gn"], gt=p["gt"], gnw=p["gnw"], gtw=p["gtw"], mu=p["mu"],
               dt=DT, steps=steps, skin=0.1 * D_MEAN, lx=box[0], ly=box[1])
    cmd = [lmp, "-in", os.path.join(HERE, "lammps", "in.bed"), "-log", log, "-screen", "none"]
    for k, v in var.items():
        cmd += ["-var", k, f"{v:.10g}" if isinstance(v, float) else str(v)]
    return cmd


def run_lammps(a, st, scene, workdir):
    lmp = shutil.which("lmp")
    mpirun = shutil.which("mpirun")
    if lmp is None or mpirun is None:
        return None, "lmp or mpirun not found"
    log = os.path.join(workdir, f"lammps_{st['diameter'].shape[0]}.log")
    cmd = [mpirun, "--allow-run-as-root", "-np", str(a.lammps_np)] + lammps_command(lmp, st, scene, workdir, a.steps, log)
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
    text = ""
    if os.path.exists(log):
        with open(log) as fh:
            text = fh.read()
    mt = re.search(r"Loop time of ([0-9.eE+-]+) on (\d+) procs for (\d+) steps with (\d+) atoms", text)
    if proc.returncode != 0 or mt is None:
        tail = (text + proc.stdout + proc.stderr)[-2000:]
        return None, f"LAMMPS failed (rc {proc.returncode}): {tail}"
    sec, procs, steps, atoms = float(mt.group(1)), int(mt.group(2)), int(mt.group(3)), int(mt.group(4))
    ver = re.search(r"LAMMPS \(([^)]*)\)", text)
    shown = " ".join(os.path.relpath(c, ROOT) if os.path.isabs(c) and c.startswith(ROOT) else c for c in cmd)
    return dict(code="LAMMPS", version=ver.group(1) if ver else "?", procs=procs, beads=atoms, steps=steps,
                seconds=sec, psps=atoms * steps / sec, ms_per_step=1e3 * sec / steps, command=shown,
                params=lammps_params(scene), log=log), None


# ------------------------------------------------------------------ main
def main(argv=None):
    argv = harness.argv_of(argv)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--beads", type=int, default=None, help="beads (default 32768; 4096 with --quick)")
    ap.add_argument("--arch", default="cpu", choices=("cpu", "cuda", "gpu", "vulkan", "metal"))
    ap.add_argument("--threads", type=int, default=None, help="CPU threads (default: all cores)")
    ap.add_argument("--precision", default="f64", choices=("f64", "mixed", "f32"),
                    help="time.precision of the timed runs (a section of its own when not f64)")
    ap.add_argument("--steps", type=int, default=None, help="timed steps per run (default 2000; 200 with --quick)")
    ap.add_argument("--warmup", type=int, default=20)
    ap.add_argument("--repeat", type=int, default=None,
                    help="timed runs of each code, alternating (default 3; 1 with --quick)")
    ap.add_argument("--split-steps", type=int, default=None, help="steps timed kernel by kernel (default 100; 5 with --quick)")
    ap.add_argument("--relax", type=int, default=None,
                    help="relaxation steps when the bed is built (default 8000; 1000 with --quick)")
    ap.add_argument("--quench", type=int, default=0, help="zero velocities every this many relaxation steps (0: never)")
    ap.add_argument("--relax-e-n", type=float, default=0.3, help="normal restitution during the relaxation")
    ap.add_argument("--footprint", type=float, default=None, help="box side, m (default: see the docstring)")
    ap.add_argument("--cache", default="cold", choices=("cold", "warm"),
                    help="cold: a fresh empty Taichi offline cache; warm: the user's cache")
    ap.add_argument("--no-lammps", action="store_true")
    ap.add_argument("--lammps-np", type=int, default=2)
    ap.add_argument("--out", default=None, help="results folder (default benchmarks/results[/quick])")
    ap.add_argument("--quick", action="store_true", help="a small bed and a short run (checks the script)")
    ap.add_argument("--rebuild-bed", action="store_true")
    ap.add_argument("--prepare-only", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--bed", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    for key, full, quick in (("beads", 32768, 4096), ("steps", 2000, 200), ("repeat", 3, 1),
                             ("split_steps", 100, 5), ("relax", 8000, 1000)):
        if getattr(a, key) is None:
            setattr(a, key, quick if a.quick else full)
    if a.footprint is None:
        a.footprint = default_footprint(a.beads)
    cache_dir = str(harness.CACHE)
    os.makedirs(cache_dir, exist_ok=True)
    if a.bed is None:
        a.bed = bed_path(a.beads, a.footprint)
    if a.prepare_only:
        return prepare(a)

    if a.rebuild_bed or not os.path.exists(a.bed):
        cmd = [sys.executable, "-m", "benchmarks.dem_throughput", "--prepare-only", "--beads", str(a.beads),
               "--arch", a.arch, "--relax", str(a.relax), "--quench", str(a.quench), "--relax-e-n",
               repr(a.relax_e_n), "--footprint", repr(a.footprint), "--bed", a.bed]
        if a.threads:
            cmd += ["--threads", str(a.threads)]
        print("building the bed:", " ".join(cmd), flush=True)
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, cwd=ROOT)
        print(f"bed built in {time.perf_counter() - t0:.1f} s", flush=True)
    st = dict(np.load(a.bed))
    n = st["diameter"].shape[0]
    t0 = time.perf_counter()
    contacts = count_contacts(st["position"], st["diameter"], st["box"])
    print(f"bed: {n} beads, box {st['box'].tolist()} m, {contacts['per_bead']:.2f} bead contacts/bead "
          f"(overlap > 0), {contacts['wall_per_bead']:.3f} wall contacts/bead, rattlers {contacts['rattlers']:.3f} "
          f"(counted in {time.perf_counter() - t0:.1f} s)", flush=True)

    tmp_cache = None
    if a.cache == "cold":
        tmp_cache = tempfile.mkdtemp(prefix="ticache_")
        os.environ["TI_OFFLINE_CACHE_FILE_PATH"] = tmp_cache
    lam_runs, lam_errors = [], []

    def lammps_turn(r, scene):
        if not lam_errors:  # until LAMMPS fails once
            res, err = run_lammps(a, st, scene, cache_dir)
            if res:
                lam_runs.append(res)
                print(f"  run {r + 1}: LAMMPS {res['ms_per_step']:.2f} ms/step", flush=True)
            else:
                lam_errors.append(err)

    info = harness.machine()
    ours, _scene = run_ours(a, st, None if a.no_lammps else lammps_turn)
    machine = harness.machine_line(ours["arch"], a.threads, a.precision, info)
    if tmp_cache:
        shutil.rmtree(tmp_cache, ignore_errors=True)
    t_ours = harness.Timing(ours["seconds_each"])
    print(f"ours: {ours['psps']:.3e} particle-steps/s (ms/step min / median / max {t_ours.ms(a.steps)}), "
          f"compile {ours['compile_s']:.2f} s (offline cache {a.cache}), peak RSS {ours['peak_rss_mib']:.0f} MiB",
          flush=True)
    print("split (ms/step): " + ", ".join(f"{k} {v:.3f}" for k, v in ours["split_ms"].items()), flush=True)
    why = "--no-lammps" if a.no_lammps else (lam_errors[0] if lam_errors else None)
    lam = None
    if lam_runs:
        lam = dict(min(lam_runs, key=lambda x: x["seconds"]))
        lam["seconds_each"] = [x["seconds"] for x in lam_runs]
        print(f"LAMMPS: {lam['psps']:.3e} particle-steps/s (ms/step "
              f"{harness.Timing(lam['seconds_each']).ms(a.steps)}) on {lam['procs']} ranks", flush=True)
    else:
        print(f"LAMMPS skipped: {why}", flush=True)

    mem = f"{ours['peak_rss_mib']:.0f} RSS"
    if ours.get("gpu_process_mib") is not None:
        mem += f"; GPU {ours['gpu_process_mib']:.0f}"
    if ours["arch"] not in ("x64", "arm64"):
        mem += f"; fields {ours['field_mib']:.0f}"
    head = ["code", "arch", "threads/ranks", "beads", "steps", "ms/step (min / median / max)",
            "particle-steps/s (fastest)", "compile s", "peak MiB"]
    rows = [["dpib_taichi", ours["arch"], ours["threads"] or "all", n, a.steps, t_ours.ms(a.steps),
             f"{ours['psps']:.3e}", f"{ours['compile_s']:.2f} ({a.cache} cache)", mem]]
    text = []
    if lam:
        rows.append([f"LAMMPS {lam['version']} gran/hooke/history", "cpu", f"{lam['procs']} MPI", lam["beads"],
                     lam["steps"], harness.Timing(lam["seconds_each"]).ms(a.steps), f"{lam['psps']:.3e}", "-", "-"])
    text.append(harness.markdown_table(head, rows))
    if lam:
        text.append(f"Ratio ours / LAMMPS (particle-steps/s, the fastest of {a.repeat} alternating runs of each): "
                    f"**{ours['psps'] / lam['psps']:.3f}**.\n")
    else:
        text.append(f"LAMMPS not run: {why}.\n")
    split = ours["split_ms"]
    tot = sum(split.values())
    text.append(f"Kernel split (ms/step over {ours['split_steps']} more steps, a sync after each kernel; the "
                f"reorder every {ours['reorder_steps']} steps and the list rebuilds ({ours['split_rebuilds']} in "
                f"these steps) amortised; the timed run rebuilt the lists {ours.get('timed_rebuilds', '?')} times "
                f"in {a.steps} steps):\n")
    text.append(harness.markdown_table([*split, "sum"], [[f"{split[k]:.3f} ({100 * split[k] / tot:.0f}%)"
                                                          for k in split] + [f"{tot:.3f}"]]))
    text.append(f"Bed: {contacts['per_bead']:.2f} bead-bead contacts per bead (overlap > 0, numpy cell grid), "
                f"{contacts['wall_per_bead']:.3f} wall contacts per bead, {100 * contacts['rattlers']:.1f}% beads "
                f"with none; history slots in use after the run: {ours['hist_contacts_per_bead']:.2f} per bead "
                f"(each pair's owner only); max overlap {ours['max_overlap']:.2e} d; box "
                f"{[round(float(v), 4) for v in st['box']]} m; grid {ours['grid']} cells.\n")
    if lam:
        text.append(f"LAMMPS command: `{lam['command']}`\n")
    body = "\n".join(text)
    print()
    print(body)
    out_dir = a.out or str(harness.RESULTS / "quick" if a.quick else harness.RESULTS)
    os.makedirs(out_dir, exist_ok=True)
    cmd = harness.command("dem_throughput", argv)
    tag = "" if a.precision == "f64" else f", {a.precision}"
    page = harness.write_section("dem_throughput", f"{ours['arch']}, {n} beads{tag}", body, cmd, machine,
                                 "DEM throughput", PAGE_INTRO, out=out_dir)
    raw = os.path.join(out_dir, f"dem_throughput_{ours['arch']}_{n}{tag.replace(', ', '_')}.json")
    with open(raw, "w") as fh:
        json.dump(dict(command=cmd, date=harness.today(), machine=harness.machine(), contacts=contacts, ours=ours,
                       lammps=lam, lammps_skipped=why, ratio=(ours["psps"] / lam["psps"]) if lam else None,
                       bed=dict(relax_steps=int(st["relax_steps"]), quench=int(st["quench"]),
                                layers=int(st["layers"]), seed=int(st["seed"]))), fh, indent=1, default=float)
    print(f"\nwrote {page} and {raw}")


PAGE_INTRO = (
    "Particle-steps per second of the DEM alone on a settled bed (0.5 mm beads, Table-1 contacts, "
    "dt = 2e-6 s, five walls, gravity), against LAMMPS's gran/hooke/history on the same bed and "
    "machine. Both codes run alternately in one invocation, so they share the machine's slow and "
    "fast minutes: on a shared machine the ratio is the figure to read, not the absolute times. "
    "The two codes' physics differ in detail (ours: dashpots at predicted velocities, the contact "
    "window integrated within the step, per-pair damping; LAMMPS: one damping per unit mass, set "
    "here at the mean pair), see benchmarks/dem_throughput.py.")


if __name__ == "__main__":
    main()
