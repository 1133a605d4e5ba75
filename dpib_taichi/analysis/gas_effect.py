"""The gas's effect on an impact: runs with gas against their twins without (Xu et al. 2013,
Figs. 6, 7, 9, 10 and 11), at several system sizes.

A *twin* is the same impact scene on the same prepared bed with the ``[fluid]`` section left
out: no drag on the beads, no gas force on the intruder. The quantities, in the frame of
:mod:`dpib_taichi.analysis.kinematics` (time from first contact, z up from the bed surface):

- **Direct effect** (Figs. 9 and 10): ``r(t) = |F_gas,z| / |F_contact,z|`` over the
  penetration (contact to stop), its peak and its impulse-weighted value
  ``int |F_gas,z| dt / int |F_contact,z| dt`` (:func:`kinematics.force_ratio_stats`: rows
  where ``|F_contact,z|`` is at least 1% of its largest value).
- **Total effect** (Fig. 11): ``R(t) = |F_with gas(t)| / |F_without gas(t)|``, F the force
  of the bed and the gas on the intruder (contact + gas, gravity left out; vector norms),
  the twin's record interpolated to the run's times, both from their own first contact,
  over the rows where both are penetrating. The force on an intruder in a granular bed
  fluctuates by order one from row to row (force chains forming and breaking), so R is also
  given smoothed: both forces averaged over a window of ``SMOOTH_WINDOW sqrt(D / g)`` before
  the ratio. Summaries: the median of the smoothed R and its 10-90% range, and the impulse
  ratio ``int |F_with| dt / int |F_without| dt`` over the common penetration.
- **Bed and drag regime** (why the direct effect grows as it does): the prepared bed's
  solid fraction phi and its Kozeny-Carman factor ``K = (1 - phi)^3 / phi^2`` (Darcy drag at a
  given slip goes as 1 / (K d^2)); and, in one snapshot of a run with gas, over the gas cells
  near the sphere (voidage below 0.8, centres within a diameter of its surface, holding beads),
  the mean slip ``|u - v_beads|`` (u the cell's gas velocity, v_beads its beads' mean velocity),
  the mean particle Reynolds number ``Re_p = rho_g eps |slip| d / mu`` and the mean ratio of
  Ergun's inertial term to its viscous one, ``1.75 rho_g eps |slip| d / (150 (1 - eps) mu)``
  (:func:`drag_regime`).
- **Stopping time and depth** (Figs. 6 and 7): ``t_stop`` (the first zero crossing of v,
  the paper's definition) and the depth at that moment, ``d = -z(t_stop)`` (the deepest
  point; the runs of the study end shortly after the stop, so the end of the record is not
  the resting depth).

No Taichi; numpy, matplotlib (Agg, no pyplot) and h5py through kinematics.load_run.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .kinematics import Kinematics, RunData, force_ratio_stats, load_run, run_kinematics

SMOOTH_WINDOW = 0.05  # of sqrt(D / g): 1.7 ms for a 12 mm sphere, 0.87 ms for 3 mm


@dataclass
class Run:
    """One impact record: the raw data and its kinematics."""

    data: RunData
    k: Kinematics

    @property
    def diameter(self) -> float:
        return 2.0 * self.data.radius

    @property
    def t_scale(self) -> float:
        """sqrt(D / g), s: Katsuragi & Durian's time scale of the stop."""
        return math.sqrt(self.diameter / self.data.gravity)

    def total_force(self) -> np.ndarray:
        """(n, 3) contact + gas force on the intruder, N."""
        return self.data.force_contact + self.data.force_fluid


def load(path) -> Run:
    data = load_run(path)
    return Run(data=data, k=run_kinematics(data))


def kozeny(phi: float) -> float:
    """Kozeny-Carman's permeability factor (1 - phi)^3 / phi^2 of a packing of solid fraction phi."""
    return (1.0 - phi) ** 3 / phi ** 2


def drag_regime(snapshot, d: float, rho_g: float, mu: float, box) -> dict:
    """The drag regime near the sphere in one snapshot file (module docstring): cells, mean
    slip (m/s), mean Re_p and the mean Ergun inertial / viscous ratio; d the mean bead
    diameter, box the domain's size (m; the gas cells are box / shape of the voidage)."""
    import h5py
    with h5py.File(snapshot, "r") as f:
        u, eps = np.asarray(f["fluid/velocity"]), np.asarray(f["fluid/voidage"])
        x, v = np.asarray(f["particles/position"]), np.asarray(f["particles/velocity"])
        centre, radius = np.asarray(f["intruder/position"]), float(np.asarray(f["intruder/radius"]))
        t = float(f.attrs["time"])
    n = np.array(eps.shape)
    h = np.asarray(box, float) / n
    cell = np.ravel_multi_index(np.clip((x / h).astype(int), 0, n - 1).T, n)
    count = np.bincount(cell, minlength=n.prod()).reshape(n)
    v_mean = np.stack([np.bincount(cell, weights=v[:, c], minlength=n.prod()).reshape(n)
                       for c in range(3)], axis=-1) / np.maximum(count, 1)[..., None]
    slip = np.linalg.norm(u - v_mean, axis=-1)
    centres = (np.indices(n).transpose(1, 2, 3, 0) + 0.5) * h
    gap = np.linalg.norm(centres - centre, axis=-1) - radius
    near = (eps < 0.8) & (gap > 0.0) & (gap < 2.0 * radius) & (count > 0)
    e, w = eps[near], slip[near]
    return dict(time=t, cells=int(near.sum()), slip=float(w.mean()),
                re_p=float((rho_g * e * w * d / mu).mean()),
                inertial=float((1.75 * rho_g * e * w * d / (150.0 * (1.0 - e) * mu)).mean()))


def stop_depth(r: Run) -> float:
    """Depth of the intruder's bottom below the surface at the stop, m (NaN without a stop)."""
    k = r.k
    return float(-np.interp(k.t_stop, k.t, k.z)) if math.isfinite(k.t_stop) else math.nan


def floor_clearance(r: Run) -> float:
    """Height of the intruder's bottom above the floor at the stop, in intruder diameters (the
    bed surface less the depth; NaN without a stop): where it falls to about a bead diameter
    the floor, not the bed, stopped the intruder."""
    return (r.data.bed_surface - stop_depth(r)) / r.diameter


def direct(r: Run) -> dict:
    """The direct effect: peak and impulse-weighted |F_gas,z| / |F_contact,z| (see the module)."""
    s = force_ratio_stats(r.k)
    return dict(ratio_peak=s["force_ratio_peak"], ratio_impulse=s["impulse_ratio"])


def _smooth(y: np.ndarray, rows: int) -> np.ndarray:
    """Centred moving average over ``rows`` rows (odd; shrunk at the ends)."""
    if rows <= 1:
        return y.copy()
    half = rows // 2
    c = np.concatenate(([0.0], np.cumsum(y)))
    i = np.arange(y.shape[0])
    lo, hi = np.maximum(i - half, 0), np.minimum(i + half + 1, y.shape[0])
    return (c[hi] - c[lo]) / (hi - lo)


def _trapezoid(y: np.ndarray, t: np.ndarray) -> float:
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)))


def total_ratio(with_gas: Run, without: Run) -> dict:
    """R(t) = |F_with gas| / |F_without gas| over the common penetration (see the module).

    Returns t (s from contact), raw and smoothed R (NaN where the twin's force is zero), and
    the summaries median, p10, p90 (of the smoothed R) and impulse (int |F_with| / int |F_without|).
    """
    a, b = with_gas, without
    t_end = min(x for x in (a.k.t_stop, b.k.t_stop, a.k.t[-1], b.k.t[-1]) if math.isfinite(x))
    sel = (a.k.t >= 0.0) & (a.k.t <= t_end)
    t = a.k.t[sel]
    fa = np.linalg.norm(a.total_force(), axis=1)
    fb_all = np.linalg.norm(b.total_force(), axis=1)
    fb = np.interp(t, b.k.t, fb_all)
    dt_row = float(np.median(np.diff(a.k.t))) if a.k.t.shape[0] > 1 else 1.0
    rows = 2 * int(round(0.5 * SMOOTH_WINDOW * a.t_scale / dt_row)) + 1
    sa, sb = _smooth(fa, rows)[sel], _smooth(np.interp(a.k.t, b.k.t, fb_all), rows)[sel]
    with np.errstate(divide="ignore", invalid="ignore"):
        raw = np.where(fb > 0.0, fa[sel] / fb, np.nan)
        smooth = np.where(sb > 0.0, sa / sb, np.nan)
    ok = np.isfinite(smooth)
    out = dict(t=t, raw=raw, smooth=smooth, window_rows=rows,
               median=math.nan, p10=math.nan, p90=math.nan, impulse=math.nan)
    if ok.any():
        out["median"], out["p10"], out["p90"] = (float(np.percentile(smooth[ok], q)) for q in (50, 10, 90))
    if t.shape[0] >= 2:
        ia = _trapezoid(fa[sel], t)
        ib = _trapezoid(fb, t)
        out["impulse"] = ia / ib if ib > 0.0 else math.nan
    return out


def pair_row(v0: float, with_gas: Run | None, without: Run | None) -> dict:
    """One table row of a size: the direct effect, the stop and depth with and without gas and
    their differences, and the Fig. 11 summaries (NaN for what a missing run leaves out)."""
    nan = math.nan
    row = dict(v0=v0, ratio_peak=nan, ratio_impulse=nan, depth_gas=nan, depth_nogas=nan,
               t_stop_gas=nan, t_stop_nogas=nan, R_median=nan, R_p10=nan, R_p90=nan, R_impulse=nan,
               clearance=nan)
    if with_gas is not None:
        row.update(direct(with_gas))
        row.update(depth_gas=stop_depth(with_gas), t_stop_gas=with_gas.k.t_stop)
    if without is not None:
        row.update(depth_nogas=stop_depth(without), t_stop_nogas=without.k.t_stop)
    row["clearance"] = min((floor_clearance(x) for x in (with_gas, without) if x is not None), default=nan)
    if with_gas is not None and without is not None:
        tr = total_ratio(with_gas, without)
        row.update(R_median=tr["median"], R_p10=tr["p10"], R_p90=tr["p90"], R_impulse=tr["impulse"])
    row["depth_change"] = row["depth_gas"] - row["depth_nogas"]
    row["t_stop_change"] = row["t_stop_gas"] - row["t_stop_nogas"]
    return row


# ----------------------------------------------------------------------------- figures
def _figure(ncols: int, nrows: int = 1, width: float = 3.6, height: float = 3.0, sharey=False):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=(width * ncols, height * nrows), layout="constrained")
    FigureCanvasAgg(fig)
    axes = np.atleast_2d(fig.subplots(nrows, ncols, sharey=sharey, squeeze=False))
    return fig, axes


def _colour(v0: float, vmax: float):
    from .plots import IMPACT_CMAP
    return IMPACT_CMAP(min(1.0, abs(v0) / vmax))


def figure_direct(sizes: dict, path) -> Path:
    """Figs. 9/10: r(t) = |F_gas,z| / |F_contact,z| against time, one panel per size.
    sizes: {label: {v0: Run with gas}}."""
    vmax = max((abs(v) for runs in sizes.values() for v in runs), default=1.0)
    fig, axes = _figure(len(sizes), sharey=True)
    for ax, (label, runs) in zip(axes[0], sizes.items()):
        for v0 in sorted(runs):
            k = runs[v0].k
            pen = k.penetration() & (np.abs(k.f_contact_z) >= 0.01 * np.abs(k.f_contact_z[k.penetration()]).max())
            ax.plot(k.t[pen] * 1e3, k.force_ratio[pen] * 100.0, lw=0.8, color=_colour(v0, vmax),
                    label=f"{v0:g} m/s")
        ax.set_title(label)
        ax.set_xlabel("time since first contact (ms)")
        ax.set_yscale("log")
        ax.grid(True, which="both", lw=0.3, alpha=0.5)
    axes[0][0].set_ylabel(r"$|F_{gas,z}| / |F_{contact,z}|$ (%)")
    axes[0][-1].legend(fontsize=7, title="$|v_0|$", title_fontsize=7)
    fig.savefig(path, dpi=120)
    return Path(path)


def figure_total(sizes: dict, path, control: dict | None = None) -> Path:
    """Fig. 11: |F with gas| / |F without gas| against time for the given speeds, one panel per
    size, smoothed (thick) over the raw ratio (thin). sizes: {label: {v0: (Run, twin Run)}};
    control: {label: (Run, Run)} a pair without any gas difference (a perturbed twin), drawn in grey."""
    vmax = max((abs(v) for runs in sizes.values() for v in runs), default=1.0)
    fig, axes = _figure(len(sizes), sharey=True)
    for ax, (label, pairs) in zip(axes[0], sizes.items()):
        for v0 in sorted(pairs):
            tr = total_ratio(*pairs[v0])
            c = _colour(v0, vmax)
            ax.plot(tr["t"] * 1e3, tr["raw"], lw=0.3, color=c, alpha=0.35)
            ax.plot(tr["t"] * 1e3, tr["smooth"], lw=1.2, color=c, label=f"{v0:g} m/s")
        if control and label in control:
            tr = total_ratio(*control[label])
            ax.plot(tr["t"] * 1e3, tr["smooth"], lw=1.2, color="0.55", ls="--", label="no gas, perturbed")
        ax.axhline(1.0, color="0.3", lw=0.6)
        ax.set_yscale("log")
        ax.set_ylim(0.25, 4.0)
        ax.set_yticks([0.25, 0.5, 1.0, 2.0, 4.0], ["0.25", "0.5", "1", "2", "4"])
        ax.minorticks_off()
        ax.set_title(label)
        ax.set_xlabel("time since first contact (ms)")
        ax.grid(True, which="both", lw=0.3, alpha=0.5)
    axes[0][0].set_ylabel(r"$|F_{with\ gas}| / |F_{without\ gas}|$ (-)")
    axes[0][-1].legend(fontsize=7)
    fig.savefig(path, dpi=120)
    return Path(path)


def figure_stop_depth(rows: dict, path) -> Path:
    """Figs. 6 and 7: t_stop and depth against v0, with gas (solid) and without (dashed), per size;
    the lower row in units of sqrt(D / g) and D. rows: {label: (D m, g m/s^2, [pair_row, ...])}."""
    fig, axes = _figure(2, 2, width=4.0, height=3.0)
    markers = "osD^v"
    for i, (label, (D, g, table)) in enumerate(rows.items()):
        v = np.array([r["v0"] for r in table])
        ts = math.sqrt(D / g)
        for key, j, unit, scale in (("t_stop", 0, "ms", 1e3), ("depth", 1, "mm", 1e3)):
            for gas, ls in (("gas", "-"), ("nogas", "--")):
                y = np.array([r[f"{key}_{gas}"] for r in table])
                c = f"C{i}"
                kw = dict(color=c, ls=ls, marker=markers[i % len(markers)], ms=4,
                          mfc=c if gas == "gas" else "none")
                axes[0][j].plot(v, y * scale, label=f"{label}, {'gas' if gas == 'gas' else 'no gas'}", **kw)
                axes[1][j].plot(v, y / (ts if key == "t_stop" else D), **kw)
            axes[0][j].set_ylabel(f"{'stopping time' if key == 't_stop' else 'depth at the stop'} ({unit})")
            axes[1][j].set_ylabel(r"$t_{stop} / \sqrt{D/g}$" if key == "t_stop" else r"depth / $D$")
    for ax in axes.ravel():
        ax.set_xlabel("impact speed $|v_0|$ (m/s)")
        ax.grid(True, lw=0.3, alpha=0.5)
    axes[0][0].legend(fontsize=6)
    fig.savefig(path, dpi=120)
    return Path(path)


def figure_summary(rows: dict, path) -> Path:
    """The study in one figure (README): the impulse-weighted direct ratio and the Fig. 11
    impulse ratio against v0, one line per size. rows: as :func:`figure_stop_depth`."""
    fig, axes = _figure(2, width=4.0)
    for i, (label, (_, _, table)) in enumerate(rows.items()):
        v = [r["v0"] for r in table]
        axes[0][0].plot(v, [100.0 * r["ratio_impulse"] for r in table], marker="o", color=f"C{i}", label=label)
        axes[0][1].plot(v, [r["R_impulse"] for r in table], marker="o", color=f"C{i}", label=label)
    axes[0][0].set_ylabel(r"$\int|F_{gas,z}|dt / \int|F_{contact,z}|dt$ (%)")
    axes[0][0].set_title("direct: gas / contact force", fontsize=9)
    axes[0][1].set_ylabel(r"$\int|F_{with}|dt / \int|F_{without}|dt$ (-)")
    axes[0][1].set_title("total: with gas / without gas", fontsize=9)
    axes[0][1].axhline(1.0, color="0.3", lw=0.6)
    for ax in axes[0]:
        ax.set_xlabel("impact speed $|v_0|$ (m/s)")
        ax.grid(True, lw=0.3, alpha=0.5)
    axes[0][0].legend(fontsize=7)
    fig.savefig(path, dpi=120)
    return Path(path)
