"""What a loaded scene reports: the derived quantities as `dpib check` prints them
(:func:`describe`), as run-file attributes (:func:`derived_attrs`), and the memory estimate,
counted from the field tables the model's parts allocate from (:mod:`dpib_taichi.physics.layout`).

A scene without beads says nothing about beads (no bead lines, neighbour cells or run-time
estimate); one where nothing can touch prints no contact laws.
"""
from __future__ import annotations

import math

import numpy as np

from ..physics.dem.constants import NEIGHBOURS
from ..physics.dem.layout import dem_capacities, dem_fields
from ..physics.layout import field_bytes, intruder_fields
from . import derived as dv

# throughput measured on a 2-core machine like CI's (benchmarks/results/dem_throughput.md),
# the basis of `dpib check`'s run-time estimate: DEM only (benchmarks/dem_throughput.py, 32768
# beads: 8.5e6 particle-steps/s); a coupled step with gas and intruder, the crater
# (scenes/crater.toml, 47,296 beads, 18.2-18.7 ms a step: 2.6e6)
MEASURED_THROUGHPUT = 8.5e6
MEASURED_COUPLED_THROUGHPUT = 2.6e6


def grid_bytes(cells, precision: str, solver: str = "mgpcg", periodic=(), ib: bool = False) -> int:
    """Bytes of the gas (the Grid, the FlowSolver and its PressureSolver on the CPU), counted
    from the tables they allocate from (physics/fluid/layout.py)."""
    from ..physics.fluid.layout import gas_bytes  # here: a scene without gas imports nothing of it
    return gas_bytes(cells, solver, periodic, ib, precision)


def memory_parts(d: dict, n_beads: int, cells, n_markers: int | None = None) -> dict:
    """Bytes of each part a run allocates, {"DEM": ..., "intruder": ..., "gas": ...,
    "exchange": ..., "immersed boundary": ...} (the parts the scene has), from the field tables
    the parts allocate from (physics.layout): the DEM at the capacities model.build gives it
    (dem_capacities), the gas as the CPU allocates it (on a GPU the multigrid's packed copies
    of its serial levels follow SERIAL_BELOW_GPU and the whole-solve arrays are left out:
    fluid/layout.gas_bytes(cpu=False) counts that). Taichi's own runtime (its kernels) and the
    host's copies of the state during output are not counted."""
    prec = d["time"]["precision"]
    N, C = dem_capacities(n_beads, cells)
    fluid, intruder = "fluid" in d, "intruder" in d
    parts = {"DEM": field_bytes(dem_fields(N, C, d["contact"]["slots"], NEIGHBOURS, fluid, intruder), prec)}
    if intruder:
        parts["intruder"] = field_bytes(intruder_fields(), prec)
    if fluid:
        f = d["fluid"]
        from ..coupling.layout import exchange_fields, ib_fields  # (only a scene with gas)
        from ..physics.fluid.layout import gas_bytes
        parts["gas"] = gas_bytes(f["cells"], f["solver"], d["domain"]["periodic"], intruder, prec)
        parts["exchange"] = field_bytes(exchange_fields(N, f["cells"]), prec)
        if intruder and n_markers is not None:
            parts["immersed boundary"] = field_bytes(ib_fields(n_markers), prec)
    return parts


def memory_bytes(d: dict, n_beads: int, cells, n_markers: int | None = None) -> int:
    """The memory estimate of a run (bytes): the sum of :func:`memory_parts`."""
    return int(sum(memory_parts(d, n_beads, cells, n_markers).values()))


def mib(nbytes: float) -> str:
    """Bytes as MiB for a report line: three significant digits, whole MiB from 1000 up."""
    v = nbytes / 2 ** 20
    return f"{v:,.0f}" if v >= 1000 else f"{v:.3g}"


def _hours(seconds: float) -> str:
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


def _dem_step(scene) -> str:
    dd = scene.derived
    if not math.isinf(dd["t_c_min"]):
        return f"DEM step         dt = {dd['dt']:.4g} s = t_c,min / {dd['steps_per_collision']:.4g}"
    why = "time.dem_dt" if scene.data["time"]["dem_dt"] is not None else "the flow step's limit"
    return f"DEM step         dt = {dd['dt']:.4g} s ({why}: nothing in this scene can touch)"


def describe(scene) -> str:
    """The derived quantities, one per line, as `dpib check` prints them."""
    dd = scene.derived
    data = scene.data
    lpp, lpw = dd["law_pp"], dd["law_pw"]
    beads = dd["n_beads"] > 0
    coupled = scene.has("fluid")
    rate = MEASURED_COUPLED_THROUGHPUT if coupled else MEASURED_THROUGHPUT
    lines = [f"scene            {scene.name}"]
    if beads:
        lines += [
            f"beads            {dd['n_beads']}  (d = {dd['d_mean']:.4g} m, range {dd['d_min']:.4g} .. {dd['d_max']:.4g} m)",
            f"bead mass        {dd['m_mean']:.4g} kg (mean)",
        ]
        if "t_c_pp" in dd:
            lines += [
                f"bead-bead        k_n = {lpp.k_n:.4g} N/m  k_t = {lpp.k_t:.4g} N/m  e_n = {lpp.e_n:g}  "
                f"e_t = {lpp.e_t:g}  friction = {lpp.friction:g}",
                f"                 eta_n = {dd['eta_n_pp']:.4g} kg/s  eta_t = {dd['eta_t_pp']:.4g} kg/s  "
                f"t_c = {dd['t_c_pp']:.4g} s (mean pair), {dd['t_c_pp_min']:.4g} s (smallest pair)",
                f"bead-wall        k_n = {lpw.k_n:.4g} N/m  k_t = {lpw.k_t:.4g} N/m  e_n = {lpw.e_n:g}  "
                f"e_t = {lpw.e_t:g}  friction = {lpw.friction:g}",
                f"                 eta_n = {dd['eta_n_pw']:.4g} kg/s  eta_t = {dd['eta_t_pw']:.4g} kg/s  "
                f"t_c = {dd['t_c_pw']:.4g} s (mean bead), {dd['t_c_pw_min']:.4g} s (smallest)",
            ]
        else:
            lines.append("contacts         none: nothing in this scene can touch (no [contact])")
    lines += [
        _dem_step(scene),
        f"steps            {dd['end_steps']} to t = {data['time']['end']:g} s",
        f"box              {' x '.join(f'{x:g}' for x in data['domain']['size'])} m; walls "
        f"{', '.join(data['domain']['walls']) or 'none'}"
        + (f"; periodic {', '.join(data['domain']['periodic'])}" if data["domain"]["periodic"] else ""),
    ]
    if scene.has("intruder"):
        i = data["intruder"]
        lines.append(f"intruder         D = {i['diameter']:g} m  m = {dd['intruder_mass']:.4g} kg  mode {i['mode']}  "
                     f"start {[round(x, 6) for x in dd['intruder_position']]} m  v0 = {i['velocity']} m/s"
                     + (f"  (bed surface {dd['bed_surface']:.5g} m)" if "bed_surface" in dd else ""))
        times = ([f"{dd['t_c_pi_min']:.4g} s (bead-intruder, smallest bead)"] if beads and "t_c_pi_min" in dd else []) \
            + ([f"{dd['t_c_iw']:.4g} s (intruder-wall)"] if "t_c_iw" in dd else [])
        if times:
            lines.append(f"                 t_c = {', '.join(times)}")
    if beads:
        lines.append(f"neighbour cells  {dd['cells'][0]} x {dd['cells'][1]} x {dd['cells'][2]}")
    lines.append(f"memory estimate  {mib(dd['memory_bytes'])} MiB ({dd['memory_bytes']} bytes) of fields")
    if beads:
        lines.append(f"run-time est.    {_hours(dd['n_beads'] * dd['end_steps'] / rate):s} of stepping on 2 CPU cores at the "
                     f"measured {rate:.2g} particle-steps/s of {'a coupled crater step' if coupled else 'the DEM alone'} "
                     "(benchmarks/results/dem_throughput.md; rendering adds to it; GPU throughput not measured yet)")
    if scene.has("fluid"):
        fl = data["fluid"]
        lines += [
            f"gas              rho = {fl['density']:g} kg/m^3  mu = {fl['viscosity']:g} Pa s  cells {fl['cells']} "
            f"(h = {', '.join(f'{x:.4g}' for x in dd['flow_h'])} m)",
            f"flow step        dt_f = {dd['flow_dt']:.4g} s = {dd['n_sub']} DEM steps (CFL limit {dd['flow_dt_cfl']:.4g} s at "
            f"u_max = {dd['flow_u_max']:.4g} m/s, viscous limit {dd['flow_dt_visc']:.4g} s)",
            f"pressure solve   {fl['solver']}, relative residual {fl['tolerance']:g}, at most {fl['max_iterations']} iterations",
        ]
        slow = [f"{a}: {fl['cells']['xyz'.index(a)]}" for a in data["domain"]["periodic"]
                if fl["cells"]["xyz".index(a)] % 4 and fl["cells"]["xyz".index(a)] > 2]
        if slow and fl["solver"] == "mgpcg":
            lines.append(f"                 note: the multigrid does not coarsen a periodic axis whose cell count is not "
                         f"a multiple of 4 ({', '.join(slow)}): more iterations; 4 * 2^k cells solve fastest")
        if scene.has("intruder"):
            i = data["intruder"]
            lines.append(f"immersed bound.  D/h = {dd['intruder_d_over_h']:.3g}, {dd['n_markers']} markers, "
                         f"{i['forcing_iterations']} forcing passes, retraction {i['retraction']:g} h")
    parts = (["DEM"] if beads else []) + (["gas"] if scene.has("fluid") else []) \
        + (["intruder"] if scene.has("intruder") else []) + (["renderer"] if scene.has("render") else [])
    lines.append(f"physics          {' + '.join(parts) if parts else 'nothing moves (no beads, gas or intruder)'}")
    return "\n".join(lines)


def derived_attrs(scene) -> dict:
    """Derived quantities as flat HDF5-friendly attributes (SI units)."""
    out = {}
    for k, v in scene.derived.items():
        if isinstance(v, dv.ContactLaw):
            for f in ("k_n", "k_t", "e_n", "e_t", "friction"):
                out[f"{k}.{f}"] = getattr(v, f)
        elif isinstance(v, (int, float, np.integer, np.floating)):
            out[k] = v
        elif isinstance(v, list):
            out[k] = np.asarray(v)
    return out
