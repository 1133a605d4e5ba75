"""IB drag on a fixed sphere: C_D error against D/h and run time, and the box's confinement.

The case is dpib_taichi.validation.ib_drag (tests/validation/test_ib_sphere_drag.py has the why):
a fixed sphere of diameter D in uniform flow U at Re = rho U D/mu, eps = 1, free-slip side walls,
inflow plate 4 D upstream (z-), open outflow (z+); n_md = 3 forcing passes, markers retracted by
r_d h. The box is fixed in units of D (default 8 D x 8 D x 11.2 D, Re = 50: 12.8 D long, the
test's box), so refining D/h changes only the resolution, not the confinement. Each run starts
from uniform flow and marches t_end D/U at the explicit limit of flow_dt (the test's t_end:
Re = 1: 3, Re = 10: 5, Re = 50: 8 D/U). C_D = 2 F_z/(rho U^2 pi D^2/4) after the last step
against Schiller-Naumann C_D = (24/Re)(1 + 0.15 Re^0.687); error = C_D/C_SN - 1.

Modes:
    resolution (default): D/h in --dh (4 5 8 10) at --rd (0.5), and at --rd-compare (e.g. 0.3)
        for the D/h in --compare-dh (default: those >= 8). Writes DIR/ib_drag/ib_drag_re<Re>.csv
        and .png (log-log |error| against the march wall seconds and against D/h), and the
        section "Re = <Re>: C_D against D/h" of the results page DIR/ib_drag.md with the
        observed order (least-squares slope of log|error| against log(D/h), positive when the
        error falls as D/h grows; and against log(march seconds)).
    confinement (--widths W1 W2 W3 at one --dh): the same case in boxes W x W (in D) of the
        length (--length; with --zc 8 the plate 8 D upstream: give --length 4 D longer to keep
        the length behind the sphere). Writes DIR/ib_drag/ib_drag_confinement_re<Re>_dh<dh>_t<t>[_zc<z>].csv
        and .md with the fit C = C_inf + k (D/W)^p through three widths. The resolution mode
        then prints a "confinement-corrected" column: the factor C(16 D wide, plate 8 D
        upstream)/C(8 D, 4 D) at that coarse D/h, assumed independent of D/h (the uncorrected
        C_D stays the headline).
    upstream (--upstream Z1 Z2 Z3): the sphere Z D from the inflow plate at one --dh, --width.

Wall seconds: march_s is the march after the first step (the first step holds the Taichi
compile for a new grid, in first_s with the build); total_s = both. Rows are appended to the
CSV as they finish, each with its date; --resume skips the (D/h, r_d, width) rows already there
(so a long sweep can be resumed, or split across invocations, and the page redrawn from the
CSV with no run at all).

    python -m benchmarks.ib_drag_accuracy [--re 50] [--dh 4 5 8 10] [--rd 0.5]
        [--rd-compare 0.3] [--compare-dh 8 10] [--t-end T] [--length L] [--width 8]
        [--widths 8 12 16] [--zc 4] [--upstream 4 6 8] [--threads N] [--resume] [--out DIR]
"""
import argparse
import csv
import datetime
import itertools
import math
import os

import numpy as np

from benchmarks import harness
from dpib_taichi.validation import ib_drag as case

FIELDS = ["re", "dh", "rd", "n_md", "width_D", "length_D", "zc_D", "cells", "n_cells", "t_end_DU",
          "steps", "cd", "cd_tail_mean", "cd_sn", "error", "cd_clift", "error_clift", "drift_last_DU", "slip",
          "init", "warm_s", "first_s", "march_s", "total_s", "ms_per_step", "when"]
PAGE_INTRO = ("A fixed sphere in uniform flow (dpib_taichi.validation.ib_drag) against Schiller-Naumann, "
              "at the resolutions D/h = 4 to 10 (`python -m benchmarks.ib_drag_accuracy`). Data and plots: "
              "`ib_drag/` beside this page.")


def _tag(x):
    return f"{x:g}".replace(".", "p")


def run_row(re, dh, rd, width, length, t_end, zc=4.0, log=print, warm=None):
    cells = case.box_cells(dh, width=width, length=length)
    log(f"  Re = {re:g}, D/h = {dh:g}, r_d = {rd:g}, box {width:g} D x {length:g} D: "
        f"sphere {zc:g} D from the inflow, cells {cells} ({int(np.prod(cells))}), t_end {t_end:g} D/U")
    r = case.run(re, cells=cells, t_end=t_end, z_c=zc, dh=dh, rd=rd, log=log,
                 init=warm["state"] if warm else None)
    ref = case.schiller_naumann(re)
    row = dict(re=re, dh=dh, rd=rd, n_md=r["n_md"], width_D=width, length_D=length, zc_D=zc,
               cells="x".join(map(str, cells)), n_cells=r["n_cells"], t_end_DU=t_end,
               steps=r["steps"], cd=r["cd"], cd_tail_mean=float(np.mean(r["hist"][len(r["hist"]) // 2:])),
               cd_sn=ref, error=r["cd"] / ref - 1.0,
               cd_clift=case.clift(re), error_clift=r["cd"] / case.clift(re) - 1.0,
               drift_last_DU=r["drift"], slip=r["slip"], init=warm["label"] if warm else "uniform",
               warm_s=warm["wall_s"] if warm else 0.0, first_s=r["first_step_s"],
               march_s=r["march_s"], total_s=r["wall_s"],
               ms_per_step=1e3 * r["march_s"] / max(1, r["steps"] - 1),
               when=datetime.datetime.now().strftime("%Y-%m-%d %H:%M"))
    log(f"  -> C_D = {row['cd']:.4f} (SN {ref:.4f}, error {row['error']:+.2%}), drift over the "
        f"last D/U {row['drift_last_DU']:+.2%}, slip {row['slip']:.3f} m/s, {row['steps']} steps, "
        f"march {row['march_s']:.0f} s, total {row['total_s']:.0f} s")
    return row


def read_rows(path):
    if not os.path.exists(path):
        return []
    with open(path) as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        for k in FIELDS:
            if k in ("cells", "when", "init"):
                continue
            if k in r and r[k] not in ("", None):
                r[k] = float(r[k])
    return rows


def append_row(path, row):
    new = not os.path.exists(path)
    with open(path, "a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=FIELDS)
        if new:
            w.writeheader()
        w.writerow({k: row.get(k) for k in FIELDS})


def warm_label(warm_from):
    return "uniform" if not warm_from else f"D/h {warm_from[0]:g} at {warm_from[1]:g} D/U"


def _done(rows, dh, rd, width, length, t_end, zc=4.0, init="uniform"):
    for r in rows:
        if (r.get("init") or "uniform") != init:
            continue
        if abs((r.get("zc_D") or 4.0) - zc) > 1e-9:
            continue
        if (abs(r["dh"] - dh) < 1e-9 and abs(r["rd"] - rd) < 1e-9 and abs(r["width_D"] - width) < 1e-9
                and abs(r["length_D"] - length) < 1e-9 and abs(r["t_end_DU"] - t_end) < 1e-9):
            return True
    return False


def slope(x, y):
    """Least-squares slope of log y against log x (nan with fewer than two points)."""
    pts = [(a, b) for a, b in zip(x, y) if a > 0 and b > 0 and math.isfinite(b)]
    if len(pts) < 2:
        return float("nan")
    return float(np.polyfit(np.log([p[0] for p in pts]), np.log([p[1] for p in pts]), 1)[0])


def _bisect(f, a, b, tol=1e-12):
    """A root of f in [a, b] by bisection (None without a sign change)."""
    fa, fb = f(a), f(b)
    if not fa * fb <= 0.0:
        return None
    for _ in range(200):
        m = 0.5 * (a + b)
        fm = f(m)
        if fa * fm <= 0.0:
            b = m
        else:
            a, fa = m, fm
        if b - a < tol:
            break
    return 0.5 * (a + b)


def confinement_fit(widths, cds):
    """C = C_inf + k (1/W)^p through three (W, C): returns (C_inf, k, p) (nan if no root)."""
    (w1, c1), (w2, c2), (w3, c3) = sorted(zip(widths, cds))
    # (c1 - c2)/(c2 - c3) = (w1^-p - w2^-p)/(w2^-p - w3^-p)
    target = (c1 - c2) / (c2 - c3)
    def f(p):
        return (w1 ** -p - w2 ** -p) / (w2 ** -p - w3 ** -p) - target

    p = _bisect(f, 0.05, 12.0)
    if p is None:
        return float("nan"), float("nan"), float("nan")
    k = (c1 - c2) / (w1 ** -p - w2 ** -p)
    return c1 - k * w1 ** -p, k, p


def _study_factor(pattern, key, at):
    """C_inf/C(at) from the study files matching pattern (key: "width_D" or "zc_D"; the file with
    the longest t_end whose fit exists), as (factor, file, dh, p, t_end) or None."""
    import glob
    found = []
    for path in glob.glob(pattern):
        rows = read_rows(path)
        if rows:
            found.append((-rows[0]["t_end_DU"], path))
    for _t, path in sorted(found):
        rows = sorted(read_rows(path), key=lambda r: r[key])
        xs = [r[key] for r in rows]
        if len(set(xs)) < 3 or at not in xs:
            continue
        c_inf, _k, p = confinement_fit(xs[:3], [r["cd"] for r in rows[:3]])
        c_at = next(r["cd"] for r in rows if r[key] == at)
        if not math.isfinite(c_inf):
            # not monotone (the unsteadiness left at t_end exceeds the trend): the plateau, the
            # mean of the two farthest settings, when those agree within 0.5%
            a, b = rows[-2]["cd"], rows[-1]["cd"]
            if abs(a / b - 1.0) < 0.005:
                c_inf, p = 0.5 * (a + b), "plateau"
        if math.isfinite(c_inf):
            return c_inf / c_at, os.path.basename(path), rows[0]["dh"], p, rows[0]["t_end_DU"]
    return None


def confinement_factor(out_dir, re, width=8.0, zc=4.0):
    """(total factor, description) from the width study (C_inf/C(width) at z_c = 4 D) and the
    upstream study (C_inf/C(z_c) in a wider box) of this Re, each where its fit exists; they are
    multiplied (assumed separable and independent of D/h). None without either."""
    import glob
    bigs = []
    for big in glob.glob(os.path.join(out_dir, f"ib_drag_confinement_re{_tag(re)}_dh*_zc*.csv")):
        b = read_rows(big)
        if b:
            bigs.append((-b[0]["t_end_DU"], big))
    for _t, big in sorted(bigs):  # the longest march first
        b = read_rows(big)
        ref = big.split("_zc")[0] + ".csv"
        if not os.path.exists(ref):
            continue
        narrow = [r for r in read_rows(ref) if r["width_D"] == width and (r.get("zc_D") or 4.0) == zc]
        if narrow:
            bb, nn = max(b, key=lambda r: r["width_D"]), narrow[0]
            # a long march (>= 16 D/U: Re = 50, whose C_D keeps a slow oscillation of ~0.5%) uses
            # the mean over its second half
            key = "cd_tail_mean" if bb["t_end_DU"] >= 16 and bb.get("cd_tail_mean") and nn.get("cd_tail_mean") else "cd"
            f = bb[key] / nn[key]
            what = "mean C_D over t = " + f"{bb['t_end_DU'] / 2:g}-{bb['t_end_DU']:g} D/U" if key != "cd" else \
                f"C_D at t = {bb['t_end_DU']:g} D/U"
            return f, (f"direct: C({bb['width_D']:g} D wide, plate {bb['zc_D']:g} D upstream)/C({width:g} D, "
                       f"{zc:g} D) = {bb[key]:.4f}/{nn[key]:.4f} ({what}) at D/h = {bb['dh']:g} "
                       f"({os.path.basename(big)}: `python -m benchmarks.ib_drag_accuracy --re {re:g} "
                       f"--dh {bb['dh']:g} --widths {bb['width_D']:g} --zc {bb['zc_D']:g} --length "
                       f"{bb['length_D']:g} --t-end {bb['t_end_DU']:g}`, the narrow box the same with --widths "
                       f"{width:g} --zc {zc:g} --length {nn['length_D']:g}; the big box is itself slightly confined, so the corrected C_D stays an "
                       "upper bound of the unbounded one)")
    parts, total = [], 1.0
    w = _study_factor(os.path.join(out_dir, f"ib_drag_confinement_re{_tag(re)}_dh*_t*[0-9].csv"), "width_D", width)
    def how(p):
        return ("not monotone: the mean of the two farthest" if p == "plateau"
                else f"fit C_inf + k x^-p, p = {p:.2f}")
    if w:
        total *= w[0]
        parts.append(f"width: C_inf/C({width:g} D) = {w[0]:.4f} ({w[1]}, D/h = {w[2]:g}, t = {w[4]:g} D/U, "
                     f"{how(w[3])})")
    u = _study_factor(os.path.join(out_dir, f"ib_drag_upstream_re{_tag(re)}_dh*.csv"), "zc_D", zc)
    if u:
        total *= u[0]
        parts.append(f"inflow plate: C_inf/C(z_c = {zc:g} D) = {u[0]:.4f} ({u[1]}, D/h = {u[2]:g}, "
                     f"t = {u[4]:g} D/U, {how(u[3])})")
    if not parts:
        return None
    return total, "; ".join(parts)


def retraction_zero(rows, factor=1.0):
    """Per D/h run at two or more r_d: the r_d where the signed error of factor C_D crosses zero,
    by linear interpolation (extrapolation) between the two r_d nearest to it."""
    rows = [dict(r, error=(1.0 + r["error"]) * factor - 1.0) for r in rows]
    out = []
    for dh in sorted({r["dh"] for r in rows}):
        sel = sorted([r for r in rows if abs(r["dh"] - dh) < 1e-9], key=lambda r: r["rd"])
        if len(sel) < 2:
            continue
        a, b = sel[0], sel[-1]
        for x, y in itertools.pairwise(sel):
            if x["error"] * y["error"] <= 0:
                a, b = x, y
        rd_star = a["rd"] - a["error"] * (b["rd"] - a["rd"]) / (b["error"] - a["error"])
        out.append((dh, rd_star, f"r_d = {a['rd']:g}: {a['error']:+.2%} and {b['rd']:g}: {b['error']:+.2%}"))
    return out


def write_resolution(rows, re, out_dir, rd_main, argv, machine=None):
    """The section "Re = <re>: C_D against D/h" of the results page, and the sorted CSV and plot
    under out_dir/ib_drag/; returns the observed orders per r_d. machine: the machine line of
    this run (None when every row came from the CSV)."""
    data = os.path.join(out_dir, "ib_drag")
    base = os.path.join(data, f"ib_drag_re{_tag(re)}")
    rds = sorted({r["rd"] for r in rows}, key=lambda v: (v != rd_main, v))
    conf = confinement_factor(data, re, rows[0]["width_D"])
    c_clift = case.clift(re)
    lines = [(f"Box {rows[0]['width_D']:g} D x {rows[0]['width_D']:g} D x {rows[0]['length_D']:g} D "
             f"(free-slip sides, inflow plate {rows[0].get('zc_D') or 4:g} D upstream, open outflow), n_md = {int(rows[0]['n_md'])}, "
             f"t_end = {rows[0]['t_end_DU']:g} D/U from {rows[0].get('init') or 'uniform'} flow; Schiller-Naumann C_D = "
             f"{rows[0]['cd_sn']:.4f} (error = C_D/C_SN - 1, the target); 'vs Clift': against the standard "
             f"drag curve of Clift, Grace & Weber (1978), C_D = {c_clift:.4f}, for the spread between "
             "references. drift: C_D change over the last D/U. march s: wall seconds after the first step; "
             "total s adds the build and first step (Taichi compile). Rows measured from "
             f"{min(r['when'] for r in rows)} to {max(r['when'] for r in rows)} (a row is run again only "
             "without --resume)."), ""]
    inits = sorted({r.get("init") or "uniform" for r in rows})
    if inits != ["uniform"]:
        ws = max(float(r.get("warm_s") or 0.0) for r in rows)
        lines += [(f"Started from: {', '.join(inits)} (grid sequencing: that run's u, v, w, p "
                   f"interpolated onto each grid; the warm-up run took {ws:.0f} s, not in march s)."), ""]
    if conf:
        lines += [f"Confinement correction: factor {conf[0]:.4f} = " + conf[1] + "; 'corr. error' "
                  "applies it to every D/h (assumes the confinement effect does not depend on D/h"
                  + ("" if conf[1].startswith("direct") else ", and the wall and plate effects multiply")
                  + ").", ""]
    head = "| D/h | r_d | cells | C_D | error | " + ("corr. error | " if conf else "") + \
        "vs Clift (uncorr.) | drift last D/U | steps | ms/step | march s | total s |"
    lines += [head, "|" + "---|" * (head.count("|") - 1)]
    orders, corr_orders = {}, {}
    for rd in rds:
        sel = sorted([r for r in rows if abs(r["rd"] - rd) < 1e-9], key=lambda r: r["dh"])
        for r in sel:
            corr = f"{(1 + r['error']) * conf[0] - 1:+.2%} | " if conf else ""
            lines.append(f"| {r['dh']:g} | {rd:g} | {r['n_cells']:.0f} | {r['cd']:.4f} | {r['error']:+.2%} | "
                         f"{corr}{r['cd'] / c_clift - 1:+.2%} | {r['drift_last_DU']:+.2%} | {r['steps']:.0f} | {r['ms_per_step']:.0f} | "
                         f"{r['march_s']:.0f} | {r['total_s']:.0f} |")
        o_h = -slope([r["dh"] for r in sel], [abs(r["error"]) for r in sel])
        o_t = -slope([r["march_s"] for r in sel], [abs(r["error"]) for r in sel])
        orders[rd] = (o_h, o_t, len(sel))
        if conf:
            ec = [abs((1 + r["error"]) * conf[0] - 1) for r in sel]
            corr_orders[rd] = (-slope([r["dh"] for r in sel], ec), -slope([r["march_s"] for r in sel], ec))
    lines.append("")
    for rd, (o_h, o_t, n) in orders.items():
        lines.append(f"Observed order, r_d = {rd:g} ({n} D/h): {o_h:.2f} in D/h, {o_t:.2f} in march "
                     "seconds (least-squares slopes of log|error|, sign flipped: positive = the error "
                     "falls with refinement)" + (f"; confinement-corrected error: {corr_orders[rd][0]:.2f} "
                                                 f"in D/h, {corr_orders[rd][1]:.2f} in march seconds."
                                                 if rd in corr_orders else "."))
    signs = {rd: {math.copysign(1.0, r["error"]) for r in rows if abs(r["rd"] - rd) < 1e-9} for rd in rds}
    if any(len(v) > 1 for v in signs.values()):
        lines.append("The signed error changes sign along D/h (the retraction r_d h over- or "
                     "under-compensates the kernel's thickening), so a fitted order of |error| is no "
                     "asymptotic rate; see the signed column.")
    for dh, rd_star, e in retraction_zero(rows):
        lines.append(f"D/h = {dh:g}: the error is zero at r_d = {rd_star:.3f} (linear in r_d between "
                     f"{e}).")
    if conf:
        for dh, rd_star, e in retraction_zero(rows, conf[0]):
            lines.append(f"D/h = {dh:g}, confinement-corrected: zero at r_d = {rd_star:.3f} ({e}).")
    harness.write_section("ib_drag", f"Re = {re:g}: C_D against D/h", "\n".join(lines) + "\n",
                          harness.command("ib_drag_accuracy", argv),
                          machine or "no row run by this command: the rows and their wall seconds are the CSV's",
                          "Immersed boundary: sphere drag", PAGE_INTRO, out=out_dir)
    # CSV in D/h order (the incremental file is rewritten sorted)
    with open(base + ".csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=FIELDS)
        w.writeheader()
        for r in sorted(rows, key=lambda r: (r["rd"], r["dh"])):
            w.writerow({k: r.get(k) for k in FIELDS})
    plot(rows, rds, re, base + ".png")
    return orders


def plot(rows, rds, re, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for k, (rd, mk) in enumerate(zip(rds, "osd^v")):
        sel = sorted([r for r in rows if abs(r["rd"] - rd) < 1e-9], key=lambda r: r["dh"])
        e = [abs(r["error"]) for r in sel]
        col = f"C{k}"
        for a, xs in ((ax[0], [r["march_s"] for r in sel]), (ax[1], [r["dh"] for r in sel])):
            a.loglog(xs, e, "-", color=col, label=f"r_d = {rd:g}")
            for x, r in zip(xs, sel):  # filled: C_D above Schiller-Naumann, open: below
                a.plot([x], [abs(r["error"])], mk, color=col,
                       mfc=col if r["error"] > 0 else "white")
        for r in sel:
            ax[0].annotate(f"{r['dh']:g}", (r["march_s"], abs(r["error"])), fontsize=8,
                           textcoords="offset points", xytext=(4, 4))
    for a in ax:
        for tol, ls in ((0.10, ":"), (0.05, "--")):
            a.axhline(tol, color="grey", ls=ls, lw=0.8)
        a.set_ylabel("|C_D / C_D,SN - 1|")
        a.grid(True, which="both", alpha=0.3)
        a.legend(fontsize=8)
    ax[0].set_xlabel("march wall seconds (labels: D/h)")
    ax[1].set_xlabel("D/h")
    ax[1].set_xticks(sorted({r["dh"] for r in rows}))
    ax[1].get_xaxis().set_major_formatter(matplotlib.ticker.ScalarFormatter())
    ax[1].get_xaxis().set_minor_formatter(matplotlib.ticker.NullFormatter())
    fig.suptitle(f"IB fixed sphere, Re = {re:g}, {rows[0]['width_D']:g} D box, uncorrected "
                 "(filled: above SN, open: below; dotted 10%, dashed 5%)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fit_lines(rows, key, sym, what, far, near, per):
    """Markdown lines of the fit C = C_inf + k (D/x)^p through the first three rows (x = row[key],
    sorted), or of the plateau (mean of the last two) where C_D is not monotone in x."""
    lines = []
    c_inf, _k, p = confinement_fit([r[key] for r in rows[:3]], [r["cd"] for r in rows[:3]])
    if not math.isfinite(c_inf):
        lines += ["", (f"No fit: C_D is not monotone in {what} (the unsteadiness left at t_end exceeds "
                       f"the trend); the mean of the two {far} is used as the unbounded value.")]
        c_inf, p = 0.5 * (rows[-2]["cd"] + rows[-1]["cd"]), float("nan")
    fit = (f"Fit C = C_inf + k (D/{sym})^p through the three {near}: C_inf = {c_inf:.4f}"
           f", p = {p:.2f}" if math.isfinite(p) else f"C_inf (plateau) = {c_inf:.4f}")
    lines += ["", fit + f" (error vs SN {c_inf / rows[0]['cd_sn'] - 1:+.2%}); per {per}, "
              f"C({sym})/C_inf - 1: " + ", ".join(f"{r[key]:g} D {r['cd'] / c_inf - 1:+.2%}" for r in rows)]
    return lines


def write_confinement(rows, re, dh, out_dir, argv):
    t_end = rows[0]["t_end_DU"]
    zc = rows[0].get("zc_D") or 4.0
    base = os.path.join(out_dir, "ib_drag", f"ib_drag_confinement_re{_tag(re)}_dh{_tag(dh)}_t{_tag(t_end)}"
                        + ("" if zc == 4.0 else f"_zc{_tag(zc)}"))
    rows = sorted(rows, key=lambda r: r["width_D"])
    lines = [f"# IB drag, Re = {re:g}, D/h = {dh:g}: C_D against the box width", "",
             (f"Box W x W x {rows[0]['length_D']:g} D, sphere {rows[0].get('zc_D') or 4:g} D from the "
              f"inflow, r_d = {rows[0]['rd']:g}, C_D at t = {t_end:g} D/U from uniform flow."), "",
             f"`{harness.command('ib_drag_accuracy', argv)}`", "",
             "| width (D) | cells | C_D | error vs SN | drift last D/U | march s |", "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['width_D']:g} | {r['cells']} | {r['cd']:.4f} | {r['error']:+.2%} | "
                     f"{r['drift_last_DU']:+.2%} | {r['march_s']:.0f} |")
    if len(rows) >= 3:
        lines += _fit_lines(rows, "width_D", "W", "the width", "widest", "narrowest widths", "width")
    with open(base + ".md", "w") as f:
        f.write("\n".join(lines) + "\n")
    print("\n".join(lines))


def write_upstream(rows, re, dh, out_dir, argv, base):
    rows = sorted(rows, key=lambda r: r["zc_D"])
    lines = [f"# IB drag, Re = {re:g}, D/h = {dh:g}: C_D against the distance to the inflow plate", "",
             (f"Box {rows[0]['width_D']:g} D x {rows[0]['width_D']:g} D x (L0 + z_c - 4 D), the sphere z_c "
              f"from the inflow plate (so the {rows[0]['length_D'] - rows[0]['zc_D']:g} D behind it stay), "
              f"r_d = {rows[0]['rd']:g}, C_D at t = {rows[0]['t_end_DU']:g} D/U from uniform flow."), "",
             f"`{harness.command('ib_drag_accuracy', argv)}`", "",
             "| z_c (D) | length (D) | cells | C_D | error vs SN | drift last D/U | march s |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['zc_D']:g} | {r['length_D']:g} | {r['cells']} | {r['cd']:.4f} | {r['error']:+.2%} | "
                     f"{r['drift_last_DU']:+.2%} | {r['march_s']:.0f} |")
    if len(rows) >= 3:
        lines += _fit_lines(rows, "zc_D", "z_c", "z_c", "farthest", "nearest", "distance")
    with open(base + ".md", "w") as f:
        f.write("\n".join(lines) + "\n")
    print("\n".join(lines))


def main(argv=None):
    argv = harness.argv_of(argv)
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--re", type=float, default=50.0)
    ap.add_argument("--dh", type=float, nargs="+", default=[4.0, 5.0, 8.0, 10.0])
    ap.add_argument("--rd", type=float, default=0.5)
    ap.add_argument("--rd-compare", type=float, nargs="*", default=[])
    ap.add_argument("--compare-dh", type=float, nargs="*", default=None)
    ap.add_argument("--t-end", type=float, default=None, help="D/U (default: the test's per Re)")
    ap.add_argument("--length", type=float, default=None, help="box length in D (default: the test's)")
    ap.add_argument("--width", type=float, default=8.0)
    ap.add_argument("--zc", type=float, default=4.0, help="sphere centre, D downstream of the inflow")
    ap.add_argument("--widths", type=float, nargs="*", default=None,
                    help="confinement mode: these box widths (D) at the first --dh")
    ap.add_argument("--warm-from", type=float, nargs=2, default=None, metavar=("DH", "T"),
                    help="start every run from the flow of a D/h = DH run marched T D/U from "
                         "uniform flow (grid sequencing: interpolated; its wall time is warm_s)")
    ap.add_argument("--upstream", type=float, nargs="*", default=None,
                    help="upstream mode: these distances z_c (D) from the inflow plate at the first "
                         "--dh and --width, the box lengthened by z_c - 4 D")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--out", default=str(harness.RESULTS),
                    help="results folder (default benchmarks/results; data in its ib_drag/)")
    a = ap.parse_args(argv)
    arch = harness.init("cpu", "f64", threads=a.threads)
    machine = harness.machine_line(arch, a.threads, "f64")

    re = a.re
    t_end = a.t_end if a.t_end is not None else case.T_END.get(re, 8.0)
    length = a.length if a.length is not None else case.LENGTH.get(re, 12.8)
    data = os.path.join(a.out, "ib_drag")
    os.makedirs(data, exist_ok=True)

    if a.upstream:
        dh = a.dh[0]
        base = os.path.join(data, f"ib_drag_upstream_re{_tag(re)}_dh{_tag(dh)}_t{_tag(t_end)}_w{_tag(a.width)}")
        rows = read_rows(base + ".csv") if a.resume else []
        if not a.resume and os.path.exists(base + ".csv"):
            os.remove(base + ".csv")
        for zc in a.upstream:
            L = length + zc - 4.0
            if _done(rows, dh, a.rd, a.width, L, t_end, zc):
                continue
            row = run_row(re, dh, a.rd, a.width, L, t_end, zc)
            append_row(base + ".csv", row)
            rows.append(row)
        write_upstream(rows, re, dh, a.out, argv, base)
        return

    if a.widths:
        dh = a.dh[0]
        path = os.path.join(data, f"ib_drag_confinement_re{_tag(re)}_dh{_tag(dh)}_t{_tag(t_end)}"
                            + ("" if a.zc == 4.0 else f"_zc{_tag(a.zc)}") + ".csv")
        rows = read_rows(path) if a.resume else []
        if not a.resume and os.path.exists(path):
            os.remove(path)
        for w in a.widths:
            if _done(rows, dh, a.rd, w, length, t_end, a.zc):
                continue
            row = run_row(re, dh, a.rd, w, length, t_end, a.zc)
            append_row(path, row)
            rows.append(row)
        write_confinement(rows, re, dh, a.out, argv)
        return

    path = os.path.join(data, f"ib_drag_re{_tag(re)}.csv")
    rows = read_rows(path) if a.resume else []
    if not a.resume and os.path.exists(path):
        os.remove(path)
    compare_dh = a.compare_dh if a.compare_dh is not None else [d for d in a.dh if d >= 8]
    plan = [(dh, a.rd) for dh in a.dh] + [(dh, rd) for rd in a.rd_compare for dh in compare_dh]
    warm = None
    ran = False
    for dh, rd in plan:
        if _done(rows, dh, rd, a.width, length, t_end, a.zc, warm_label(a.warm_from)):
            print(f"  (done) D/h = {dh:g}, r_d = {rd:g}")
            continue
        if a.warm_from and warm is None:
            wdh, wt = a.warm_from
            print(f"  warm start: D/h = {wdh:g}, r_d = {a.rd:g}, {wt:g} D/U from uniform flow")
            w = case.run(re, cells=case.box_cells(wdh, a.width, length), t_end=wt, z_c=a.zc, dh=wdh,
                         rd=a.rd, keep_state=True)
            warm = dict(state=w["state"], wall_s=w["wall_s"], label=warm_label(a.warm_from))
            print(f"  -> C_D = {w['cd']:.4f}, drift {w['drift']:+.2%}, {w['wall_s']:.0f} s")
        row = run_row(re, dh, rd, a.width, length, t_end, a.zc, warm=warm)
        append_row(path, row)
        rows.append(row)
        ran = True
    rows = [r for r in rows if abs(r["width_D"] - a.width) < 1e-9 and abs(r["length_D"] - length) < 1e-9
            and abs(r["t_end_DU"] - t_end) < 1e-9 and abs((r.get("zc_D") or 4.0) - a.zc) < 1e-9
            and (r.get("init") or "uniform") == warm_label(a.warm_from)]
    orders = write_resolution(rows, re, a.out, a.rd, argv, machine if ran else None)
    print("wrote", harness.page_path("ib_drag", a.out))
    for rd, (o_h, o_t, n) in orders.items():
        print(f"observed order (r_d = {rd:g}, {n} D/h): {o_h:.2f} in D/h, {o_t:.2f} in march seconds")


if __name__ == "__main__":
    main()
