"""Where the DEM step's time goes: altered copies of the force kernel, timed side by side.

    python benchmarks/dem_variants.py [--mode advance|forces] [--threads 2] [--blocks 12]
                                      [--precision f64|f32] base lammpslike ...

Each named variant is a copy of the package (dpib_taichi -> dpib_<name>, under
benchmarks/.cache/variants/) whose physics/dem/solver.py has had the edits below
applied (each edit must match the source exactly once, so a solver that has
changed since stops here with the edit's name). All variants are built in one
process on the benchmark bed of dem_throughput.py (32,768 beads; its cache
must exist: run dem_throughput.py once), and timed in interleaved blocks so that
the machine's drift between minutes falls on all of them alike (in a new random order each
round, so that no variant always runs first); min and median
of the blocks are printed with their ratios to the first variant, and the median (and
quartiles) of the paired ratios: each block over the first variant's block of the same round.

  --mode forces: 20 calls of forces(dt, 0) per block on a fixed state (no kick:
      the beads do not move, the pair loop sees the same contacts every call);
  --mode advance: Model.advance(100) per block (the fused stepping of dpib run).

Variants (not physics: ceilings and costs of parts; only `base` is the code):
  base        the solver as it is
  nolaw       the contact law replaced by a trivial expression of its inputs
  noinbox     no partner share written (the partner's torque folded into the owner's)
  nowall      no bead-wall contacts
  walkonly    the list walk, distance and window tests, walls and pass 2; no pair
              in the near branch
  lammpslike  gran/hooke/history's arithmetic in our structure: dashpots at the
              half-step velocity (no vp, wp of the partner), no contact window (a
              pair touches when it overlaps), and the partner's share added straight
              into a per-bead buffer without atomics (a race between the threads:
              a ceiling, not a correct code), read once per bead in pass 2
  nowindow    a pair that does not overlap at the window centre never touches (the
              window test and its read of the partner's predicted velocity skipped)
  dtnear      the pair's stored tangential displacement read only for a pair in the near
              branch (an ended contact's is never cleared: a ceiling)
  nopass2     pass 2 adds no partner shares (its loop over the reverse list skipped)
  hoist       the kernel's constants (law, skin, gravity, box, stamp) read at the top of each
              bead's iteration instead of before the loop
  twophase    each bead's own entries first sifted without a branch (the near or held ones'
              indices into a local array), then the near ones evaluated as before
  twophase2   twophase, the sift also dropping the pairs the window's first bound rejects
  entryaos    the list entry's fields (pair_dt, pair_sm, pair_j, rpos) in one struct
  rowmajor    the cells (and so the beads after a reorder) in row-major order, x fastest and
              z slowest, as before cell_order() (the same bits)
  slabs       the cells' columns along the fast axis in row-major order, not along the Hilbert
              curve (slabs of the slowest axis; the same bits)
  inboxaos    each inbox entry's stamp beside its force and torque (one struct), not in an
              array of its own (the same bits)
  nodiv       the window's first bound without its division: |dvp|^2 (reach dt)^2 <
              (dist^2 - R_sum^2)^2 in place of |dvp| < (dist^2 - R_sum^2)/(reach dt) (a pair the
              two round apart goes on to the exact window test)
  p2select    pass 2 adds every inbox entry of the reverse list through a select on its stamp
              (no branch per entry; a stale one adds +0.0)
  control     the solver as it is, under another name: the method's own spread (two copies of
              the same code, their fields in different places)
  blocked     pass 1 as a parallel loop over blocks of 64 beads, each block a serial loop
              (blocked16, blocked256: 16, 256): Taichi's CPU loop calls the body once per
              iteration through a pointer; in a block the constants and field bases can stay
              in registers across beads (the same arithmetic, the same bits)
"""
import argparse
import importlib
import os
import shutil
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
PKG = os.path.join(ROOT, "dpib_taichi")
OUT = os.path.join(HERE, ".cache", "variants")


# twophase, twophase2: each bead's own entries sifted first (indices of the near or held ones into a
# local array of NB), then the loop as it was over those; they differ only in the sift's test
_NB = ("""        S = ti.static(self.slots)
        P = ti.static(self.pair_capacity)
""", """        S = ti.static(self.slots)
        P = ti.static(self.pair_capacity)
        NB = ti.static(self.max_neighbours)
""")


def _sift(reach_lines, near, after_dist=""):
    """The edit that puts a branch-free sift (near: its test of entry e) before the own-pair loop."""
    return ("""            e0, e1 = self.own_entries(i)
            for e in range(e0, e1):
                d_old = self.pair_dt[e]
                held = d_old.dot(d_old) > 0.0
                j = self.pair_j[e]
""", """            e0, e1 = self.own_entries(i)
            cand = ti.Vector([0] * NB)
            k = 0
            for e in range(e0, ti.min(e1, e0 + NB)):
                h0 = self.pair_dt[e]
                j0 = self.pair_j[e]
                d0 = self.nearest_image(xi - self.x[j0])
""" + reach_lines + """                dist20 = d0.dot(d0)
""" + after_dist + """                cand[k] = e
                k += ti.cast((""" + near + """) or h0.dot(h0) > 0.0, ti.i32)
            for u in range(k):
                e = cand[u]
                d_old = self.pair_dt[e]
                held = d_old.dot(d_old) > 0.0
                j = self.pair_j[e]
""")


EDITS = {
    "nolaw": [(
        """                    f_n, f_t, d_c, phi = spring_dashpot(
                        delta, nrm, v_half, v_rel, d_old, k_n, k_t, eta_n, eta_t, mu, dt)
""", """                    f_n, f_t, d_c, phi = delta * k_n, v_half, v_rel + d_old, 1.0
""")],
    "noinbox": [(
        """                        self.inbox[r] = ti.Vector([-F[0], -F[1], -F[2], t_j[0], t_j[1], t_j[2]])
                        self.inbox_stamp[r] = stamp
""", """                        ti_ += t_j * r
""")],
    "nowall": [("            if near_wall:\n", "            if near_wall and dt < 0.0:\n")],
    "walkonly": [("                if near:\n                    inv_dist",
                  "                if near and dt < 0.0:\n                    inv_dist")],
    "lammpslike": [
        ("                    v_rel = vpi - self.vp[j] + nrm.cross(ri * wpi + rj * self.wp[j])\n",
         "                    v_rel = v_half\n"),
        ("                reach = rsum + skin\n", "                reach = rsum\n"),
        ("""                        self.inbox[r] = ti.Vector([-F[0], -F[1], -F[2], t_j[0], t_j[1], t_j[2]])
                        self.inbox_stamp[r] = stamp
""", """                        self.inbox[j] = self.inbox[j] + ti.Vector([-F[0], -F[1], -F[2], t_j[0], t_j[1], t_j[2]])
"""),
        ("""            for a in range(a0, ti.min(a0 + self.rev_n[i], P)):
                if self.inbox_stamp[a] == stamp:
                    c = self.inbox[a]
                    fi += ti.Vector([c[0], c[1], c[2]])
                    ti_ += ti.Vector([c[3], c[4], c[5]])
""", """            if a0 >= 0:
                c = self.inbox[i]
                fi += ti.Vector([c[0], c[1], c[2]])
                ti_ += ti.Vector([c[3], c[4], c[5]])
                self.inbox[i] = ti.Vector([0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
""")],
    "entryaos": [(
        """        self.pair_j = ti.field(ti.i32, P)
        self.pair_owner = ti.field(ti.i32, P)
        self.rpos = ti.field(ti.i32, P)
        self.pair_dt = v3(P)
        self.pair_sm = ti.field(float, P)  # sqrt(m_eff) of the pair
""", """        self.pair_j = ti.field(ti.i32)
        self.pair_owner = ti.field(ti.i32, P)
        self.rpos = ti.field(ti.i32)
        self.pair_dt = vs()
        self.pair_sm = ti.field(float)
        ti.root.dense(ti.i, P).place(self.pair_dt, self.pair_sm, self.pair_j, self.rpos)
""")],
    "nowindow": [("                if near and dist2 >= rsum * rsum:\n",
                  "                if near and dist2 >= rsum * rsum:\n                    near = False\n                if near and dt < 0.0:\n")],
    "dtnear": [("""                d_old = self.pair_dt[e]
                held = d_old.dot(d_old) > 0.0
""", """                d_old = ti.Vector([0.0, 0.0, 0.0])
                held = False
"""), ("""                    s_m = self.pair_sm[e]  # sqrt(m_eff)
""", """                    s_m = self.pair_sm[e]  # sqrt(m_eff)
                    d_old = self.pair_dt[e]
""")],
    "nopass2": [("""            for a in range(a0, ti.min(a0 + self.rev_n[i], P)):
                if self.inbox_stamp[a] == stamp:
""", """            for a in range(a0, ti.min(a0 + self.rev_n[i], P) * 0):
                if self.inbox_stamp[a] == stamp:
""")],
    "hoist": [("""        for i in range(self.n[None]):  # pass 1
""", """        for i in range(self.n[None]):  # pass 1
            stamp = self.stamp[None]
            grav = self.gravity[None]
            box = self.box[None]
            k_n, k_t, c_n, c_t, mu = (self.law[0, 0], self.law[0, 1], self.law[0, 2],
                                      self.law[0, 3], self.law[0, 4])
            wk_n, wk_t, wc_n, wc_t, wmu = (self.law[1, 0], self.law[1, 1], self.law[1, 2],
                                           self.law[1, 3], self.law[1, 4])
            limit = self.overlap_limit[None]
            skin = self.skin[None]
            eta_n0, eta_t0 = damping_coefficients(c_n, c_t, k_n, k_t, 1.0)  # per sqrt(kg)
            weta_n0, weta_t0 = damping_coefficients(wc_n, wc_t, wk_n, wk_t, 1.0)
""")],
    "twophase": [_sift("""                reach0 = ri + self.radius[j0] + skin
""", "dist20 < reach0 * reach0 and dist20 > 0.0"), _NB],
    "twophase2": [_sift("""                rsum0 = ri + self.radius[j0]
                reach0 = rsum0 + skin
""", "dist20 < reach0 * reach0 and dist20 > 0.0 and (dist20 < rsum0 * rsum0 or dvp0.dot(dvp0) >= bound0 * bound0)",
                        """                dvp0 = vpi - self.vp[j0]
                bound0 = (dist20 - rsum0 * rsum0) / (reach0 * dt + 1e-300)
"""), _NB],
    "rowmajor": [("        col_stride, fast, rank = cell_order(grid)\n",
                  "        col_stride, fast, rank = cell_order(grid, fast=0, curve=False)\n")],
    "slabs": [("        col_stride, fast, rank = cell_order(grid)\n",
               "        col_stride, fast, rank = cell_order(grid, curve=False)\n")],
    "inboxaos": [("""        self.inbox = ti.Vector.field(6, float, P)  # (force, torque) on the partner
        self.inbox_stamp = ti.field(ti.i32, P)
""", """        self.inbox = ti.Vector.field(6, float)  # (force, torque) on the partner
        self.inbox_stamp = ti.field(ti.i32)
        ti.root.dense(ti.i, P).place(self.inbox, self.inbox_stamp)
""")],
    "nodiv": [("""                    bound = (dist2 - rsum * rsum) / (reach * dt + 1e-300)
                    if dvp.dot(dvp) < bound * bound:
""", """                    gap2 = dist2 - rsum * rsum
                    rdt = reach * dt
                    if dvp.dot(dvp) * (rdt * rdt) < gap2 * gap2:
""")],
    "p2select": [("""                if self.inbox_stamp[a] == stamp:
                    c = self.inbox[a]
                    fi += ti.Vector([c[0], c[1], c[2]])
                    ti_ += ti.Vector([c[3], c[4], c[5]])
""", """                on = self.inbox_stamp[a] == stamp
                c = self.inbox[a]
                for k in ti.static(range(3)):
                    fi[k] += ti.select(on, c[k], 0.0)
                    ti_[k] += ti.select(on, c[k + 3], 0.0)
""")],
    "control": [("        for i in range(self.n[None]):  # pass 1\n",
                 "        for i in range(self.n[None]):  # pass 1 (control: the same code)\n")],
    "base": [],
}


def _blocked(src, width=64):
    """Pass 1's loop over beads as a parallel loop over blocks of `width` beads, each a serial loop."""
    head = "        for i in range(self.n[None]):  # pass 1\n"
    tail = "        moving = kick != 0 and self.fixed[None] == 0\n"
    a, b = src.index(head), src.index(tail)
    body = src[a + len(head):b]
    body = "".join("    " + ln if ln.strip() else ln for ln in body.splitlines(True))
    new = (f"        n_b = self.n[None]\n        ti.loop_config(block_dim=4)\n        for blk in range((n_b + {width - 1}) // {width}):  # pass 1\n"
           f"            for i in range(blk * {width}, ti.min(blk * {width} + {width}, n_b)):\n")
    return src[:a] + new + body + src[b:]


TRANSFORMS = {"blocked": _blocked, "blocked16": lambda s: _blocked(s, 16), "blocked256": lambda s: _blocked(s, 256)}


def package(name):
    return "dpib_" + name.replace("+", "_")


def make_variant(name):
    """Copy the package to OUT/dpib_<name> and apply the variant's edits (a+b: both); exits on a mismatch."""
    parts = name.split("+")
    bad = [p for p in parts if p not in EDITS and p not in TRANSFORMS]
    if bad:
        raise SystemExit(f"unknown variant {bad[0]!r}: choose from {', '.join(sorted({**EDITS, **TRANSFORMS}))}")
    dst = os.path.join(OUT, package(name))
    shutil.rmtree(dst, ignore_errors=True)
    shutil.copytree(PKG, dst, ignore=shutil.ignore_patterns("__pycache__"))
    path = os.path.join(dst, "physics", "dem", "solver.py")
    src = open(path).read()
    for p in parts:
        if p in TRANSFORMS:
            src = TRANSFORMS[p](src)
    for k, (old, new) in enumerate(e for p in parts for e in EDITS.get(p, [])):
        if src.count(old) != 1:
            raise SystemExit(f"variant {name!r}: edit {k + 1} matches the solver {src.count(old)} times "
                             f"(the solver has changed since this script was written; update EDITS)")
        src = src.replace(old, new)
    open(path, "w").write(src)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("variants", nargs="+", help="names from the list above; a+b applies the edits of both")
    ap.add_argument("--mode", default="advance", choices=("advance", "forces"))
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--blocks", type=int, default=12)
    ap.add_argument("--precision", default="f64", choices=("f64", "f32"))
    a = ap.parse_args(argv)
    sys.path.insert(0, HERE)
    import dem_throughput as B
    bed = B.bed_path(32768)
    if not os.path.exists(bed):
        raise SystemExit(f"no benchmark bed at {bed}: run python benchmarks/dem_throughput.py once (it builds the bed)")
    for name in a.variants:
        make_variant(name)
    sys.path.insert(0, OUT)
    import taichi as ti
    backend = importlib.import_module(f"{package(a.variants[0])}.backend")
    backend.init("cpu", a.precision, a.threads)
    for name in a.variants[1:]:  # one Taichi runtime for all copies
        importlib.import_module(f"{package(name)}.backend")._state.update(backend._state)
    st = dict(np.load(bed))
    n = st["diameter"].shape[0]
    box = [float(v) for v in st["box"]]
    models = []
    for name in a.variants:
        Model = importlib.import_module(f"{package(name)}.model").Model
        DEM = importlib.import_module(f"{package(name)}.physics.dem.solver").DEM
        toml_text = importlib.import_module(f"{package(name)}.scene.toml_text")
        load_scene = importlib.import_module(f"{package(name)}.scene.load").load_scene
        scene = load_scene(text=toml_text.dumps(B.scene_dict(box)), place=False)
        m = Model(scene, DEM(n, int(np.prod(scene.derived["cells"])), scene.data["contact"]["slots"]))
        m.dem.load(st["position"], st["velocity"], st["angular_velocity"], 0.5 * st["diameter"], density=B.RHO)
        m.dem.prime(m.dt)
        m.step_index = 0
        m.step()
        m.dem.reorder()  # the beads in the variant's cell order from the start (forces mode never reorders)
        m.step()
        if a.mode == "forces":
            m.dem.forces(m.dt, 0)
        else:
            m.advance(20)
        ti.sync()
        models.append(m)
    times = {name: [] for name in a.variants}
    rng = np.random.default_rng(0)
    for _ in range(a.blocks):
        for q in rng.permutation(len(models)):  # a new order each round: no variant always first
            name, m = a.variants[q], models[q]
            ti.sync()
            t0 = time.perf_counter()
            if a.mode == "forces":
                k = 20
                for _ in range(k):
                    m.dem.forces(m.dt, 0)
            else:
                k = 100
                m.advance(k)
                m.dem.n[None]
            ti.sync()
            times[name].append(1e3 * (time.perf_counter() - t0) / k)
    print(f"mode {a.mode}, {a.threads} threads, {a.precision}, {a.blocks} blocks each, ms per "
          f"{'force call' if a.mode == 'forces' else 'step'}:")
    ref = None
    base = np.array(times[a.variants[0]])
    for name in a.variants:
        t = sorted(times[name])
        mn, md = t[0], t[len(t) // 2]
        ref = ref or (mn, md)
        # each block's time over the first variant's in the same round (neighbours in time, so the
        # machine's drift between minutes cancels): their median and quartiles
        q1, q2, q3 = np.percentile(np.array(times[name]) / base, [25, 50, 75])
        print(f"  {name:11s} min {mn:.3f}  median {md:.3f}   ratio to {a.variants[0]}: min {mn / ref[0]:.3f}, "
              f"median {md / ref[1]:.3f}; paired: median {q2:.3f} (quartiles {q1:.3f}-{q3:.3f})")


if __name__ == "__main__":
    main()
