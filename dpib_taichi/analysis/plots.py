"""Paper-style figures of intruder runs (Xu et al. 2013, Figs. 2-4 and 6-9), headless.

Uses ``matplotlib.figure.Figure`` directly (Agg canvas, no pyplot, no window, no global
state), so it runs on machines without a display and never changes the caller's backend.
Frame: time from first contact (s), z upward from the bed surface (m, of the intruder's
bottom by default), v = dz/dt (m/s), a + g from the force record (m/s^2); see
:mod:`dpib_taichi.analysis.kinematics`. Sweeps are colour-coded by the impact speed |v0|
from black (slow) to red (fast), as in the paper's Fig. 2.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.cm import ScalarMappable
from matplotlib.colors import LinearSegmentedColormap, Normalize
from matplotlib.figure import Figure

from .kinematics import Kinematics, run_kinematics, load_run, summary

IMPACT_CMAP = LinearSegmentedColormap.from_list(
    "dpib_impact", ["black", "navy", "tab:blue", "tab:green", "orange", "red"])

LABELS = {
    "t": "time since first contact t (s)",
    "z": "intruder position z (m, above the surface)",
    "v": "intruder velocity v (m/s)",
    "a": "net acceleration a + g (m/s$^2$)",
    "f": "vertical force (N)",
    "ratio": r"$|F_{gas,z}| / |F_{contact,z}|$ (-)",
    "v0": "impact speed $|v_0|$ (m/s)",
}


def _figure(width=6.0, height=4.0, nrows=1, sharex=False):
    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, 1, sharex=sharex)
    return fig, axes


def _save(fig, out_dir: Path, name: str, dpi: int) -> Path:
    path = out_dir / f"{name}.png"
    fig.savefig(path, dpi=dpi)
    return path


def _as_kinematics(item, **kw) -> Kinematics:
    if isinstance(item, Kinematics):
        return item
    return run_kinematics(load_run(item), **kw)


def _marks(ax, k: Kinematics):
    ax.axvline(0.0, color="0.6", lw=0.8, ls=":")
    if math.isfinite(k.t_stop):
        ax.axvline(k.t_stop, color="0.6", lw=0.8, ls="--")


def plot_run(run, out_dir, prefix: str = "", dpi: int = 120, t_before: float | None = None,
             **kinematics_kw) -> list[Path]:
    """z(t), v(t), a(t)+g and the forces with their ratio for one run, as PNGs.

    run: a :class:`Kinematics`, or a path to a ``run.h5`` (then kinematics_kw go to
    :func:`run_kinematics`). Rows from t = -t_before (default: 10% of the record after
    contact) to the end; dotted line at contact, dashed at the stop. Files:
    ``{prefix}z_t.png, v_t.png, a_plus_g_t.png, forces_t.png`` in out_dir (created).
    Returns their paths.
    """
    k = _as_kinematics(run, **kinematics_kw)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if t_before is None:
        t_before = 0.1 * max(float(k.t[-1]), 0.0)
    sel = k.t >= -t_before
    title = k.label or "intruder"
    paths = []
    for key, y, name in (("z", k.z, "z_t"), ("v", k.v, "v_t"), ("a", k.a_plus_g, "a_plus_g_t")):
        fig, ax = _figure()
        ax.plot(k.t[sel], y[sel], color="k", lw=1.2)
        ax.axhline(0.0, color="0.8", lw=0.6)
        _marks(ax, k)
        ax.set_xlabel(LABELS["t"])
        ax.set_ylabel(LABELS[key])
        ax.set_title(f"{title}: $v_0$ = {k.v0:.3g} m/s")
        paths.append(_save(fig, out, prefix + name, dpi))
    fig, (ax1, ax2) = _figure(6.0, 6.0, nrows=2, sharex=True)
    ax1.plot(k.t[sel], k.f_contact_z[sel], color="tab:blue", label="contact $F_{contact,z}$")
    ax1.plot(k.t[sel], k.f_fluid_z[sel], color="tab:red", label="gas $F_{gas,z}$")
    ax1.axhline(k.mass * k.gravity, color="0.5", lw=0.8, ls="-.", label="weight $mg$")
    _marks(ax1, k)
    ax1.set_ylabel(LABELS["f"])
    ax1.legend(loc="best", fontsize="small")
    ax1.set_title(f"{title}: forces on the intruder")
    ax2.plot(k.t[sel], k.force_ratio[sel], color="k", lw=1.0)
    _marks(ax2, k)
    ax2.set_xlabel(LABELS["t"])
    ax2.set_ylabel(LABELS["ratio"])
    pen = k.penetration() & np.isfinite(k.force_ratio)
    if pen.any():  # the grazing first rows can make the ratio huge: scale to the penetration
        hi = float(np.nanquantile(k.force_ratio[pen], 0.98))
        if math.isfinite(hi) and hi > 0.0:
            ax2.set_ylim(0.0, 1.2 * hi)
    paths.append(_save(fig, out, prefix + "forces_t", dpi))
    return paths


def plot_sweep(runs, out_dir, prefix: str = "sweep_", dpi: int = 120,
               kd: tuple[float, float] | None = None, uehara: dict | None = None,
               **kinematics_kw) -> list[Path]:
    """The paper's sweep figures, colour-coded by impact speed, as PNGs.

    runs: Kinematics objects or run.h5 paths. Files (prefix + name): z_t (Fig. 2), v_t
    (Fig. 3), a_plus_g_t (Fig. 4), end_oscillation (Fig. 8: z - z_stop against t - t_stop
    after the stop), force_ratio (Fig. 9), stopping_time (Fig. 6: t_stop against |v0|),
    final_depth (Fig. 7: d = -z_end against |v0|). kd = (d1, k): overlay the KD law's
    stopping time and depth (for the runs' mass and gravity); uehara = keyword arguments of
    :func:`uehara_depth` except v0 (diameter, density_ball, density_bulk, friction): overlay
    its depth. Returns the paths.
    """
    from .kd_fit import kd_integrate, kd_penetration_depth, uehara_depth

    ks = [_as_kinematics(r, **kinematics_kw) for r in runs]
    if not ks:
        raise ValueError("plot_sweep: no runs")
    ks.sort(key=lambda k: abs(k.v0))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    speeds = np.array([abs(k.v0) for k in ks])
    norm = Normalize(vmin=0.0, vmax=max(float(speeds.max()), 1e-12))
    colours = [IMPACT_CMAP(norm(s)) for s in speeds]

    def colourbar(fig, ax):
        sm = ScalarMappable(norm=norm, cmap=IMPACT_CMAP)
        fig.colorbar(sm, ax=ax, label=LABELS["v0"])

    paths = []
    for key, attr, name, title in (("z", "z", "z_t", "intruder position (Fig. 2)"),
                                   ("v", "v", "v_t", "intruder velocity (Fig. 3)"),
                                   ("a", "a_plus_g", "a_plus_g_t",
                                    "net acceleration (Fig. 4)")):
        fig, ax = _figure(7.0, 4.5)
        for k, c in zip(ks, colours):
            sel = k.t >= 0.0
            ax.plot(k.t[sel], getattr(k, attr)[sel], color=c, lw=1.0)
        ax.axhline(0.0, color="0.8", lw=0.6)
        ax.set_xlabel(LABELS["t"])
        ax.set_ylabel(LABELS[key])
        ax.set_title(title)
        colourbar(fig, ax)
        paths.append(_save(fig, out, prefix + name, dpi))

    fig, ax = _figure(7.0, 4.5)
    for k, c in zip(ks, colours):
        if math.isfinite(k.t_stop):
            post = k.after_stop()
            z_stop = float(np.interp(k.t_stop, k.t, k.z))
            ax.plot(k.t[post] - k.t_stop, k.z[post] - z_stop, color=c, lw=1.0)
    ax.set_xlabel("time since the stop $t - t_{stop}$ (s)")
    ax.set_ylabel("$z - z(t_{stop})$ (m)")
    ax.set_title("end oscillation (Fig. 8)")
    colourbar(fig, ax)
    paths.append(_save(fig, out, prefix + "end_oscillation", dpi))

    fig, ax = _figure(7.0, 4.5)
    hi = 0.0
    for k, c in zip(ks, colours):
        pen = k.penetration() & np.isfinite(k.force_ratio)
        ax.plot(k.t[pen], k.force_ratio[pen], color=c, lw=1.0)
        if pen.any():
            hi = max(hi, float(np.nanquantile(k.force_ratio[pen], 0.98)))
    if hi > 0.0:
        ax.set_ylim(0.0, 1.2 * hi)
    ax.set_xlabel(LABELS["t"])
    ax.set_ylabel(LABELS["ratio"])
    ax.set_title("gas-to-contact force ratio during penetration (Fig. 9)")
    colourbar(fig, ax)
    paths.append(_save(fig, out, prefix + "force_ratio", dpi))

    rows = [summary(k) for k in ks]
    t_stop = np.array([r["t_stop"] for r in rows])
    depth = np.array([r["final_depth"] for r in rows])
    curve_v = np.linspace(0.0, float(speeds.max()) * 1.05, 25)
    m, g = ks[0].mass, ks[0].gravity
    for name, y, ylabel, title in (("stopping_time", t_stop, "stopping time $t_{stop}$ (s)",
                                    "stopping time (Fig. 6)"),
                                   ("final_depth", depth, "final depth $d = -z_{end}$ (m)",
                                    "final penetration depth (Fig. 7)")):
        fig, ax = _figure()
        ax.scatter(speeds, y, c=colours, edgecolors="k", zorder=3, label="runs")
        if kd is not None:
            d1, kk = kd
            if name == "stopping_time":
                dt = min(d1, m * g / kk) / max(float(speeds.max()), 0.5) / 400.0
                yk = [kd_integrate(-s, d1, kk, m, g, dt=dt, t_max=5.0)[4] for s in curve_v]
            else:
                yk = [kd_penetration_depth(s, d1, kk, m, g) for s in curve_v]
            ax.plot(curve_v, yk, color="red", lw=1.2,
                    label=f"KD law, $d_1$ = {d1:.3g} m, k = {kk:.3g} N/m")
        if uehara is not None and name == "final_depth":
            yu = [uehara_depth(s, g=g, **uehara) for s in curve_v]
            ax.plot(curve_v, yu, color="tab:blue", ls="--", lw=1.2, label="Uehara et al. 2003")
        ax.set_xlabel(LABELS["v0"])
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.set_xlim(left=0.0)
        ax.set_ylim(bottom=0.0)
        if kd is not None or uehara is not None:
            ax.legend(loc="best", fontsize="small")
        paths.append(_save(fig, out, prefix + name, dpi))
    return paths


SERIES_LABELS = {"kinetic_energy": ("kinetic energy (J)", True),
                 "max_overlap": ("largest overlap (fraction of the smaller diameter)", False),
                 "elastic_energy": ("elastic energy in the contacts (J)", True)}


def plot_series(run, out_dir, prefix: str = "series_", dpi: int = 120) -> list:
    """The /series diagnostics of a run file (kinetic energy, largest overlap, elastic energy
    against time), one PNG each, for runs without an intruder; returns the paths."""
    import os

    import h5py

    from ..errors import UsageError
    with h5py.File(run, "r") as f:
        if "series" not in f or "time" not in f["series"]:
            raise UsageError(f"{run}: no /series/time in the run file")
        g = f["series"]
        t = np.asarray(g["time"])
        cols = {k: np.asarray(g[k]) for k in SERIES_LABELS if k in g}
        name = str(f.attrs.get("name", Path(os.path.abspath(run)).parent.name))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for k, y in cols.items():
        fig, ax = _figure()
        ax.plot(t, y, lw=1.2)
        label, logy = SERIES_LABELS[k]
        if logy and np.all(y[1:] > 0) and y.size > 1:
            ax.set_yscale("log")
        ax.set_xlabel("time t (s)")
        ax.set_ylabel(label)
        ax.set_title(f"{name}: {k.replace('_', ' ')}")
        ax.grid(alpha=0.3)
        paths.append(str(_save(fig, out, f"{prefix}{k}", dpi)))
    return paths


def plot_runs(target, out_dir=None, log=print) -> list:
    """`dpib plot`: the figures of a run file, or of every run file in a folder
    (``*/run.h5``, ``*.h5`` but a run folder's checkpoint.h5), under out_dir (default ``<folder>/plots``); returns the paths.

    One intruder run: its Figs. 2-4 and 9; several: the sweep figures (Figs. 2-7); a run
    without an intruder, or one that ended before the first contact: its /series diagnostics.
    """
    import glob
    import os

    import h5py

    from ..errors import UsageError
    from .kinematics import NoContact
    target = os.fspath(target)
    if os.path.isfile(target):
        runs = [target]
    elif os.path.isdir(target):
        from ..output.runfile import CHECKPOINT  # a run folder's checkpoint file is no run file
        runs = sorted(set(glob.glob(os.path.join(target, "*", "run.h5")) + glob.glob(os.path.join(target, "*.h5")))
                      - set(glob.glob(os.path.join(target, CHECKPOINT))))
        if not runs:
            raise UsageError(f"{target}: no run files in it (looked for */run.h5 and *.h5)")
    else:
        raise UsageError(f"{target}: no such run file or folder")
    with_intruder, dem_only = [], []
    for r in runs:
        try:
            with h5py.File(r, "r") as f:
                (with_intruder if "intruder" in f else dem_only).append(r)
        except OSError as exc:
            raise UsageError(f"{r}: not a readable HDF5 run file ({exc})") from None
    base = target if os.path.isdir(target) else os.path.dirname(os.path.abspath(target))
    out = out_dir or os.path.join(base, "plots")
    written = []
    series_only = []  # intruder runs that ended before the first contact
    kins = []
    for r in with_intruder:
        try:
            kins.append(run_kinematics(load_run(r)))
        except NoContact as exc:  # its analysis clock starts at the first contact
            log(f"note: {r}: no intruder plots ({exc}); plotting its /series diagnostics instead")
            series_only.append(r)
    if len(kins) == 1 and not os.path.isdir(target):
        written += plot_run(kins[0], out)
    elif kins:
        written += plot_sweep(kins, out)
    for r in dem_only:
        log(f"note: {r} has no /intruder group (a DEM-only run): plotting its /series "
            "diagnostics (kinetic energy, max overlap, elastic energy) instead")
    for r in sorted(dem_only + series_only, key=runs.index):
        stem = (os.path.basename(os.path.dirname(os.path.abspath(r))) if os.path.basename(r) == "run.h5"
                else os.path.splitext(os.path.basename(r))[0])
        prefix = "series_" if len(runs) == 1 else f"{stem}_series_"
        written += plot_series(r, out, prefix=prefix)
    return written
