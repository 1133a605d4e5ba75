"""The derived numerics of a scene: contact laws and collision times, the DEM step, the
intruder's start and collision times, the flow step and the grid checks.

The DEM step is dt = t_c,min / time.dem_steps_per_collision (or time.dem_dt), with t_c,min
the shortest collision time of the pairs the scene can have: two of its smallest beads
(m_eff = m/2), a smallest bead against a wall (m_eff = m), a smallest bead against the
intruder (m_eff = m_b m_I/(m_b + m_I)), the intruder against a wall (m_eff = m_I); the
formulas are in :mod:`dpib_taichi.scene.derived`. Where nothing can touch (no [contact]),
no collision time sets the step: time.dem_dt does, or, with a gas, the flow step's limit
(one DEM step per flow step).
"""
from __future__ import annotations

import math

import numpy as np

from ..physics.dem import placement
from . import derived as dv

MIN_STEPS_PER_COLLISION = 8
F32_MIN_TOLERANCE = 1e-5  # the f32 pressure residual stalls near 1e-6..1e-5 (benchmarks/accuracy.py)
F32_FLOOR_PER_N2 = 2e-8  # ... and grows like n^2 (the operator's condition number): 1.3e-6 at 8^3, 8e-5 at 64^3
IB_MIN_D_OVER_H = 3.0  # below this the 3-cell kernels of opposite markers overlap across the sphere
# the contact law of a scene where nothing can touch (no [contact]): no spring, no dashpot, no
# friction; the kernels are given it but never meet a contact
NO_CONTACT = dv.ContactLaw(k_n=0.0, k_t=0.0, e_n=1.0, e_t=1.0, friction=0.0)


def f32_min_tolerance(cells) -> float:
    """The smallest relative pressure residual an f32 solve reliably reaches on a grid of `cells`:
    max(F32_MIN_TOLERANCE, F32_FLOOR_PER_N2 n_max^2), from the measured MGPCG floor (rounding of
    L p at relative eps_f32 times the condition number ~ n^2; benchmarks/results/accuracy.md
    report: 1.3e-6 at 8^3, 8e-5 at 64^3; a closed 34 x 34 x 54 tank stalled at 3.2e-5)."""
    return max(F32_MIN_TOLERANCE, F32_FLOOR_PER_N2 * max(int(c) for c in cells) ** 2)


def contact_laws(d: dict) -> tuple[dv.ContactLaw, dv.ContactLaw]:
    """(bead-bead, bead-wall) laws of [contact] and [contact.wall]; NO_CONTACT for both
    without [contact]."""
    c = d["contact"]
    if c["k_n"] is None:
        return NO_CONTACT, NO_CONTACT
    return dv.contact_law(c), dv.contact_law(c.get("wall", {}), fallback=c)


def bead_numerics(law_pp, law_pw, density: float, d_min: float, d_mean: float, d_max: float,
                  contact: bool) -> dict:
    """Bead masses (smallest, mean, largest diameter) and, with a contact law, the collision
    times and dashpots: bead-bead for two mean / two smallest beads, bead-wall for one."""
    m_min, m_mean, m_max = (dv.sphere_mass(x, density) for x in (d_min, d_mean, d_max))
    out = dict(m_min=m_min, m_mean=m_mean, m_max=m_max)
    if contact:
        out.update(t_c_pp=law_pp.t_c(dv.reduced_mass(m_mean, m_mean)), t_c_pw=law_pw.t_c(m_mean),
                   t_c_pp_min=law_pp.t_c(dv.reduced_mass(m_min, m_min)), t_c_pw_min=law_pw.t_c(m_min))
    return out


def dashpots(law_pp, law_pw, m_mean: float) -> dict:
    """eta_n, eta_t of a mean bead pair (m_eff = m/2) and a mean bead against a wall (m_eff = m)."""
    return dict(eta_n_pp=law_pp.eta_n(m_mean / 2), eta_t_pp=law_pp.eta_t(m_mean / 2),
                eta_n_pw=law_pw.eta_n(m_mean), eta_t_pw=law_pw.eta_t(m_mean))


def intruder_numerics(d: dict, beads, box, law_pp, law_pw, m_min: float | None, d_mean: float | None,
                      std: float, n_unplaced, contact: bool):
    """The intruder's start position (from above_bed and the bed surface when asked), checks
    that it is inside the box and free of beads, and, with a contact law, its collision
    times: bead-intruder with m_eff = m_b m_I/(m_b + m_I) (the bead law; with bead sizes),
    intruder-wall with m_eff = m_I (the wall law)."""
    from ..analysis.kinematics import bed_surface_from_particles
    i = d["intruder"]
    problems = []
    D = i["diameter"]
    R = 0.5 * D
    m_I = dv.sphere_mass(D, i["density"])
    out = dict(intruder_mass=m_I, intruder_inertia=0.4 * m_I * R * R)
    if i.get("above_bed") is not None:
        if beads is not None and beads.n:
            surface = bed_surface_from_particles(beads.position, beads.radius)
        elif beads is not None or d_mean is None:  # no beads: the floor
            surface = 0.0
        else:  # not placed (a resume or a dry check): the fill height at the lattice solid fraction
            v_mean = math.pi / 6.0 * (d_mean ** 3 + 3.0 * d_mean * std ** 2)
            surface = n_unplaced * v_mean / (placement.PHI_FILL * box[0] * box[1])
        z_c = surface + R
        if beads is not None and beads.n:
            # lowest centre height clear of every bead under the footprint (beads stick out of
            # the half-bulk surface): z_i + sqrt((R + r_i)^2 - rho_i^2) for rho_i < R + r_i
            rho2 = (beads.position[:, 0] - 0.5 * box[0]) ** 2 + (beads.position[:, 1] - 0.5 * box[1]) ** 2
            reach2 = (R + beads.radius) ** 2
            under = rho2 < reach2
            if under.any():
                z_c = max(z_c, float(np.max(beads.position[under, 2] + np.sqrt(reach2[under] - rho2[under]))))
        pos = [0.5 * box[0], 0.5 * box[1], z_c + i["above_bed"]]
        out["bed_surface"] = float(surface)
        where = f"intruder.above_bed = {i['above_bed']:g}"
    else:
        pos = list(i["position"])
        where = f"intruder.position = {pos}"
    out["intruder_position"] = [float(x) for x in pos]
    outside = [f"{'xyz'[k]}" for k in range(3) if pos[k] - R < 0.0 or pos[k] + R > box[k]]
    if outside:
        problems.append(f"{where}: the intruder (centre {[round(x, 6) for x in pos]} m, radius {R:g} m) "
                        f"is not inside the box {box} along {', '.join(outside)}; start it inside")
    elif beads is not None and beads.n:
        dist = np.linalg.norm(beads.position - np.asarray(pos), axis=1)
        over = beads.radius + R - dist
        bad = np.nonzero(over > 0.0)[0]
        if bad.size:
            problems.append(f"{where}: the intruder overlaps {bad.size} bead(s) at the start (deepest "
                            f"{over.max():.3g} m, bead {int(bad[np.argmax(over[bad])])}); start it higher "
                            "(intruder.above_bed places it above the bed surface)")
    if contact:
        if m_min is not None:
            out["t_c_pi_min"] = law_pp.t_c(dv.reduced_mass(m_min, m_I))
        out["t_c_iw"] = law_pw.t_c(m_I)
    return out, problems


def time_step(d: dict, tc_min: float, flow_dt_max: float | None, unsafe: bool, warnings: list) -> tuple[float, list]:
    """The DEM step from the shortest collision time (inf where nothing can touch) and the
    time section; the stability limits (t_c/8, dem_steps_per_collision >= 8) are problems, or
    warnings with unsafe. flow_dt_max: the flow step's limit, the step where nothing can touch
    and time.dem_dt is not given (None without a gas)."""
    t = d["time"]
    problems, stability = [], []
    nsteps = t["dem_steps_per_collision"]
    if nsteps < 1:
        problems.append(f"time.dem_steps_per_collision = {nsteps}: must be >= 1")
    elif nsteps < MIN_STEPS_PER_COLLISION:
        stability.append(f"time.dem_steps_per_collision = {nsteps}: must be >= {MIN_STEPS_PER_COLLISION}; "
                         "fewer steps per collision time mis-integrate the spring-dashpot (restitution and "
                         "contact duration drift) and go unstable")
    if t.get("dem_dt") is not None:
        dt = t["dem_dt"]
        if dt > tc_min / MIN_STEPS_PER_COLLISION:
            stability.append(f"time.dem_dt = {dt:g} s: exceeds t_c/{MIN_STEPS_PER_COLLISION} = "
                             f"{tc_min / MIN_STEPS_PER_COLLISION:g} s for the stiffest pair "
                             f"(t_c = {tc_min:g} s); use a smaller step")
    elif math.isinf(tc_min):
        dt = flow_dt_max
        if dt is None:
            dt = 0.0
            problems.append("time.dem_dt: missing (required here: nothing in this scene can touch, so no "
                            "collision time sets the DEM step, and there is no gas whose flow step could; "
                            "give the step in s)")
    else:
        dt = tc_min / max(nsteps, 1)
    if unsafe:
        warnings += [f"{w} [passed over: --unsafe]" for w in stability]
    else:
        problems += stability
    return dt, problems


def output_steps(d: dict, dt: float) -> dict:
    """Steps between series rows, snapshots and checkpoints, and the steps to the end time."""
    end = d["time"]["end"]
    o = d["output"]
    series = o["series_interval"] or end / 100.0
    snap = o["snapshot_interval"] or end / 10.0
    ckpt = o["checkpoint_interval"] or snap
    return dict(series_steps=max(1, int(round(series / dt))), snapshot_steps=max(1, int(round(snap / dt))),
                checkpoint_steps=max(1, int(round(ckpt / dt))), end_steps=int(math.ceil(end / dt - 1e-9)))


def fluid_numerics(d: dict, box, d_mean: float | None, intr=None):
    """Flow step limit and grid checks: dt_f from the CFL and viscous limits and
    time.flow_dt_max; cells at least 3 mean diameters (Deen et al. 2007; with beads).
    Returns (numbers, problems); numbers["flow_dt_max"] is the limit, which flow_substeps
    turns into a whole number of DEM steps.

    With an intruder the CFL speed is the larger of the inflow bound U/eps_min and the
    intruder's bound: |V0| + sqrt(2 |g| L_z) when free (the speed after falling the box
    height), |V0| when prescribed, 0 when fixed; and the intruder must span at least
    IB_MIN_D_OVER_H cells (h = (hx hy hz)^(1/3))."""
    from types import SimpleNamespace

    from ..physics.fluid.flow import flow_dt
    from .report import grid_bytes
    f = d["fluid"]
    problems = []
    f32 = d["time"]["precision"] == "f32"
    tol32 = f32_min_tolerance(f["cells"])
    if f["tolerance"] is None:
        f["tolerance"] = tol32 if f32 else 1e-8
    elif f32 and f["tolerance"] < tol32:
        problems.append(f"fluid.tolerance = {f['tolerance']:g}: below what the pressure solve reaches in f32 "
                        f"(time.precision = \"f32\"; the residual stalls near max(1e-5, 2e-8 n^2) for "
                        f"{max(f['cells'])} cells along the longest axis); use at least {tol32:.2g}, or f64")
    cells = f["cells"]
    h = [box[i] / cells[i] for i in range(3)]
    if d_mean is not None and min(h) < 3.0 * d_mean * (1.0 - 1e-12):  # 1e-12: the rounding of L/n
        problems.append(f"fluid.cells = {cells}: cells of {min(h):.4g} m are smaller than 3 bead diameters "
                        f"({3 * d_mean:.4g} m); the unresolved drag closures need cells >= 3 d (use at most "
                        f"{[max(1, int(box[i] // (3 * d_mean))) for i in range(3)]} cells)")
    ramp = f["inflow_velocity"]
    u_in = abs(ramp) if isinstance(ramp, float) else max(abs(b) for _, b in ramp)
    if isinstance(ramp, list) and ramp and ramp[0][0] < 0:
        problems.append(f"fluid.inflow_velocity = {ramp}: ramp times must be >= 0")
    u_max = u_in / f["eps_min"]
    extra = {}
    if intr:
        i = d["intruder"]
        v0 = float(np.linalg.norm(i["velocity"]))
        g = float(np.linalg.norm(d["domain"]["gravity"]))
        u_int = {"free": v0 + math.sqrt(2.0 * g * box[2]), "prescribed": v0, "fixed": 0.0}[i["mode"]]
        if i["mode"] == "free" and g > 0.0:
            # in a fluid it cannot pass its terminal speed (Schiller-Naumann) unless it starts
            # faster: bound max(v0, 1.2 v_t), v_t for the density difference (rising or sinking)
            from ..coupling.drag_laws import terminal_velocity
            d_rho = abs(i["density"] - f["density"])
            v_t = terminal_velocity(i["diameter"], f["density"] + d_rho, f["density"], f["viscosity"], g) \
                if d_rho > 0.0 else 0.0
            u_int = min(u_int, max(v0, 1.2 * v_t))
        u_max = max(u_max, u_int)
        h_eff = (h[0] * h[1] * h[2]) ** (1.0 / 3.0)
        ratio = i["diameter"] / h_eff
        from ..coupling.ib import marker_count
        extra = dict(intruder_d_over_h=ratio, n_markers=marker_count(i["diameter"], h_eff), flow_u_intruder=u_int)
        if ratio < IB_MIN_D_OVER_H * (1.0 - 1e-12):
            problems.append(f"intruder.diameter = {i['diameter']:g}: spans {ratio:.3g} gas cells (h = {h_eff:.4g} m); "
                            f"the immersed boundary needs D/h >= {IB_MIN_D_OVER_H:g} (the paper uses 5; "
                            "use more fluid.cells or a larger intruder)")
        if i["retraction"] >= 0.5 * ratio:
            problems.append(f"intruder.retraction = {i['retraction']:g}: must be below D/(2h) = {0.5 * ratio:.3g} cells")
    lim = flow_dt(SimpleNamespace(h=h), u_max, f["density"], f["viscosity"])
    dt_f_max = min(lim["dt"], d["time"]["flow_dt_max"] or 1e-4)
    if intr:
        extra["flow_cfl_intruder"] = 0.5 * min(h)  # |V| dt_f must stay below this (run-time guard)
    return dict(flow_dt_max=dt_f_max, flow_dt_cfl=lim["dt_cfl"], flow_dt_visc=lim["dt_visc"],
                flow_u_max=u_max, flow_h=h, grid_bytes=grid_bytes(cells, d["time"]["precision"], f["solver"],
                                                                     d["domain"]["periodic"], "intruder" in d),
                **extra), problems


def flow_substeps(numbers: dict, dt: float) -> dict:
    """The flow step as a whole number n_sub of DEM steps within its limit: the derived flow
    quantities (flow_dt, n_sub first, as the run file has always listed them)."""
    n_sub = max(1, int(math.floor(numbers["flow_dt_max"] / dt + 1e-9)))
    rest = {k: v for k, v in numbers.items() if k != "flow_dt_max"}
    return dict(flow_dt=n_sub * dt, n_sub=n_sub, **rest)
