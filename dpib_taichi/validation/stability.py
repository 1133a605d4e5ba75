"""Stability cases: small scenes across the parameter ranges, each of which must end stable or
be refused when it is loaded (tests/stability/test_stability.py asserts it for every case;
benchmarks/stability_table.py tabulates the outcomes).

Every case must end one of two ways, never with a NaN or a traceback:

* ``stable``: the run reaches its end time through the Simulation guards (no NaN/inf, no bead
  outside the box, no contact-slot overflow, overlap below ``contact.max_overlap``), its largest
  overlap stays below that limit, and its mechanical energy never rises above the initial value
  plus the work of the sources by more than ``ENERGY_MARGIN`` of the energy in play:

      drift = max_t [E(t) - E(0) - W(t)] / E_scale <= ENERGY_MARGIN,
      E = translational + rotational kinetic + gravitational potential (-m g.x, gravity
          included) + normal spring energy (k_n delta^2 / 2 per bead-bead and bead-wall contact),
      W(t) = work of the gas on the beads, sum over flow steps of f_ext . (x_end - x_start)
          (f_ext is held over a flow step's DEM substeps; W = 0 without gas),
      E_scale = initial kinetic energy + potential energy above the floor sum m g (z - R)
          + sum over flow steps of |dW|.

  Walls are fixed (no work) and the dashpots and friction only dissipate, so a rise beyond
  the margin is numerical energy creation. The tangential springs' energy is left out of E:
  the true energy E + E_t (E_t >= 0, zero at t = 0) cannot exceed E(0) + W, so E cannot
  either, and the DEM's own elastic_energy diagnostic counts 0.5 k_t |d_t|^2 also for the
  displacement that the Coulomb reset stores in a sliding contact (d_t = -(F_t + eta_t v_t)/k_t,
  laws.spring_dashpot), which is not energy the system holds: with friction = 0 that term
  alone rises and falls with the sliding speeds although the tangential force is zero.
  ENERGY_MARGIN = 1%: velocity Verlet's energy error in a contact is a bounded oscillation of
  about (pi/N)^2/4 of the contact energy at N steps per collision (0.6% at the default N = 20,
  3.9% of one contact's energy at N = 8, a small part of E_scale in a bed); an unstable step
  grows the energy without bound.
* ``refused``: the scene is rejected when it is loaded, with a SceneError whose message names
  the offending key (e.g. ``time.dem_dt`` beyond t_c/8).

Scenes: 0.5 mm glass (2500 kg/m^3), Table-1 contacts (k_n = 100 N/m, e_n = 0.97, e_t = 0.33,
friction = 0.1) unless the case varies one of them; end time 200 collision times t_c (4,000 DEM
steps at the default t_c/20), so a case costs the same whatever k_n; gas cases 30 ms.

* dense bed: 144 beads on a face-centred-cubic lattice (solid fraction 0.74, every bead
  touching its 12 neighbours and the walls at zero overlap), random velocities (0.05 m/s rms
  per component, seeded) and spins, gravity, a closed box (all six faces walls);
* loose bed: 150 beads on a simple-cubic lattice of pitch 1.3 d, 0.15 m/s rms, gravity, closed box;
* gas: 150 beads lattice-filled from the floor of a 3 x 3 x 24 mm box (cells 1.5 mm = 3 d,
  2 x 2 x 16), air in through z- (ramped up over 5 ms), open top.
"""
from __future__ import annotations

import copy
import math
import time
import traceback
from dataclasses import dataclass, field

import numpy as np

D, RHO_P = 5e-4, 2500.0
R = D / 2
TABLE1 = dict(k_n=100.0, e_n=0.97, e_t=0.33, friction=0.1)
ALL_WALLS = ["x-", "x+", "y-", "y+", "z-", "z+"]
T_C_PER_CASE = 200          # end time in collision times (DEM cases)
GAS_END = 0.03              # s (gas cases)
ENERGY_MARGIN = 0.01        # of E_scale, see the module docstring
PROBE_STEPS = 50            # energy probe interval without gas (with gas: every flow step)
AIR = dict(density=1.2, viscosity=1.8e-5)


def u_mf():
    """Wen & Yu (1966) minimum fluidisation velocity of the beads in air (0.1885 m/s)."""
    from dpib_taichi.coupling.drag_laws import wen_yu_umf
    return wen_yu_umf(D, RHO_P, AIR["density"], AIR["viscosity"])


def t_c(k_n, e_n):
    """Bead-bead collision time (the stiffest pair of these monodisperse scenes), s."""
    from dpib_taichi.scene import derived as dv
    m = dv.sphere_mass(D, RHO_P)
    return dv.collision_time(k_n, e_n, m / 2)


# ------------------------------------------------------------------ bead sets (numpy, seeded)
def fcc_bed(n_half=(6, 6, 8), seed=1, v_rms=0.05):
    """FCC lattice (cube side a = d sqrt 2, nearest neighbours exactly d apart) in half-cell
    units (i, j, k) with i + j + k even; returns (positions, velocities, spins, box)."""
    a = D * math.sqrt(2.0)
    nx, ny, nz = n_half
    pts = np.array([(i, j, k) for k in range(nz) for j in range(ny) for i in range(nx) if (i + j + k) % 2 == 0],
                   dtype=float) * (a / 2)
    gap = 1e-3 * D  # clear of the walls by a hair: no overlap at t = 0
    pos = pts + R + gap
    box = [float(pts[:, 0].max() + 2 * (R + gap)), float(pts[:, 1].max() + 2 * (R + gap)),
           float(2.0 * (pts[:, 2].max() + 2 * (R + gap)))]
    rng = np.random.default_rng(seed)
    vel = rng.normal(0.0, v_rms, size=pos.shape)
    spin = rng.normal(0.0, v_rms / R, size=pos.shape)
    return pos, vel, spin, box


def cubic_bed(n=(5, 5, 6), pitch=1.3, seed=2, v_rms=0.15):
    """Simple-cubic lattice of pitch `pitch` d from the floor, headroom above; random velocities."""
    s = pitch * D
    g = [np.arange(k) * s + R + 0.5 * (s - D) for k in n]
    pos = np.array([(x, y, z) for z in g[2] for y in g[1] for x in g[0]])
    box = [n[0] * s, n[1] * s, 2.0 * n[2] * s]
    rng = np.random.default_rng(seed)
    vel = rng.normal(0.0, v_rms, size=pos.shape)
    spin = rng.normal(0.0, v_rms / R, size=pos.shape)
    return pos, vel, spin, box


# ------------------------------------------------------------------ scene tables
def dem_scene(bed="dense", contact=None, time_=None, name="stability"):
    """Scene tables (dict) of a closed-box DEM case; contact/time_ override TABLE1 / the default step."""
    pos, vel, spin, box = fcc_bed() if bed == "dense" else cubic_bed()
    c = dict(TABLE1, **(contact or {}))
    t = dict(time_ or {})
    if "end" not in t:
        valid = 0.0 < c["e_n"] <= 1.0 and c["k_n"] > 0.0  # else the scene is refused anyway
        t["end"] = T_C_PER_CASE * t_c(c["k_n"], c["e_n"]) if valid else 0.01
    return dict(name=name, domain=dict(size=box, walls=ALL_WALLS),
                particles=dict(diameter=D, density=RHO_P, positions=pos.tolist(), velocities=vel.tolist(),
                               angular_velocities=spin.tolist()),
                contact=c, time=t)


def gas_scene(U, name="stability_gas"):
    """Beads lattice-filled from the floor, air in through z- ramped to U over 5 ms, open top."""
    return dict(name=name, domain=dict(size=[0.003, 0.003, 0.024], walls=["x-", "x+", "y-", "y+", "z-"]),
                particles=dict(diameter=D, density=RHO_P, count=150, seed=4),
                contact=dict(TABLE1),
                fluid=dict(AIR, cells=[2, 2, 16], inflow_velocity=[[0.0, 0.0], [0.005, U]]),
                time=dict(end=GAS_END))


# ------------------------------------------------------------------ the cases
@dataclass
class Case:
    """One stability case: `scene()` gives the scene tables; expect "stable" or "refused" (then
    refuse_key: the key the SceneError message must name)."""
    name: str
    group: str
    setting: str
    scene: object  # callable -> dict
    expect: str = "stable"
    refuse_key: str | None = None


def _cases():
    out = []
    for k in (1e2, 1e3, 1e4, 1e5, 1e6):
        out.append(Case(f"k_n={k:.0e}", "stiffness", f"dense bed, k_n = {k:.0e} N/m, dt = t_c/20",
                        lambda k=k: dem_scene(contact=dict(k_n=k))))
    out.append(Case("k_n=1e2,N=8", "stiffness", "dense bed, k_n = 1e2 N/m, dt = t_c/8 (fewest allowed)",
                    lambda: dem_scene(time_=dict(dem_steps_per_collision=8))))
    # a fixed step that does not follow t_c: fine while dt <= t_c/8, refused beyond
    dt_fixed = 2e-6
    for k in (1e3, 1e4, 1e6):
        n = t_c(k, TABLE1["e_n"]) / dt_fixed
        ok = n >= 8
        out.append(Case(f"k_n={k:.0e},dt=2e-6", "stiffness",
                        f"dense bed, k_n = {k:.0e} N/m, fixed dem_dt = 2e-6 s (t_c/{n:.3g})",
                        lambda k=k: dem_scene(contact=dict(k_n=k), time_=dict(dem_dt=dt_fixed)),
                        expect="stable" if ok else "refused", refuse_key=None if ok else "time.dem_dt"))
    out.append(Case("N=6", "stiffness", "dense bed, dem_steps_per_collision = 6",
                    lambda: dem_scene(time_=dict(dem_steps_per_collision=6, end=0.01)),
                    expect="refused", refuse_key="time.dem_steps_per_collision"))
    for e in (0.1, 0.99):
        out.append(Case(f"e_n={e}", "restitution", f"dense bed, e_n = {e}",
                        lambda e=e: dem_scene(contact=dict(e_n=e))))
    out.append(Case("e_n=0.99,loose", "restitution", "loose bed, e_n = 0.99",
                    lambda: dem_scene("loose", contact=dict(e_n=0.99))))
    out.append(Case("elastic,loose", "restitution", "loose bed, e_n = e_t = 1, friction = 0 (conservative)",
                    lambda: dem_scene("loose", contact=dict(e_n=1.0, e_t=1.0, friction=0.0))))
    for e in (0.1, 0.9):
        out.append(Case(f"e_t={e}", "restitution", f"dense bed, e_t = {e}",
                        lambda e=e: dem_scene(contact=dict(e_t=e))))
    out.append(Case("e_n=0", "restitution", "dense bed, e_n = 0 (outside (0, 1])",
                    lambda: dem_scene(contact=dict(e_n=0.0)), expect="refused", refuse_key="contact.e_n"))
    for friction in (0.0, 1.0):
        out.append(Case(f"friction={friction:g}", "friction", f"dense bed, friction = {friction:g}",
                        lambda friction=friction: dem_scene(contact=dict(friction=friction))))
    out.append(Case("bed=dense", "packing", "dense bed (FCC, 144 beads, 0.05 m/s rms), Table 1",
                    lambda: dem_scene("dense")))
    out.append(Case("bed=loose", "packing", "loose bed (cubic 1.3 d, 150 beads, 0.15 m/s rms), Table 1",
                    lambda: dem_scene("loose")))
    umf = u_mf()
    for f in (1.2, 4.0):
        out.append(Case(f"U={f:g}Umf", "gas", f"gas, inflow {f:g} U_mf = {f * umf:.3f} m/s (Wen-Yu U_mf "
                        f"{umf:.4f} m/s)", lambda f=f: gas_scene(round(f * umf, 4))))
    return out


CASES = _cases()


def intruder_scene(v0, k_n, x_c=None, name="stability_intruder"):
    """A 1.5 mm glass intruder (3 d) shot down at v0 into the loose bed (cubic, 150 beads, closed
    box) from 1 mm above its top; x_c: its centre's x (default: the box centre)."""
    pos, vel, _spin, box = cubic_bed(v_rms=0.0)
    Di = 3 * D
    top = float(pos[:, 2].max()) + R
    x = 0.5 * box[0] if x_c is None else x_c
    c = dict(TABLE1, k_n=k_n)
    return dict(name=name, domain=dict(size=box, walls=ALL_WALLS),
                particles=dict(diameter=D, density=RHO_P, positions=pos.tolist(), velocities=vel.tolist()),
                contact=c,
                intruder=dict(diameter=Di, density=RHO_P, position=[x, 0.5 * box[1], top + 1e-3 + 0.5 * Di],
                              velocity=float(v0)),
                time=dict(end=max(T_C_PER_CASE * t_c(k_n, c["e_n"]), 3e-3 / v0)))


def _intruder_cases():
    """Impacts up to 20 m/s with k_n such that the intruder pressing a bead against the bed
    overlaps about v0 sqrt(m_I/k_n) = 5% of a diameter (a bead backed by the bed meets the
    intruder's whole mass, 27 bead masses: the binary estimate with m_bead would be 5x too
    small, measured: 11% at k_n from m_bead); an intruder touching a side wall as it falls; an
    intruder started inside the bed (refused). The run covers 3 mm of travel at least."""
    out = []
    m_i = RHO_P * math.pi / 6 * (3 * D) ** 3
    for v0 in (5.0, 20.0):
        k = m_i * (v0 / (0.05 * D)) ** 2
        out.append(Case(f"impact={v0:g}m/s", "intruder", f"intruder (3 d) at {v0:g} m/s into the loose bed, "
                        f"k_n = {k:.3g} N/m, dt = t_c/20", lambda v0=v0, k=k: intruder_scene(v0, k)))
    out.append(Case("intruder@wall", "intruder", "intruder touching the x- wall (centre its radius from it) falling "
                    "at 0.5 m/s onto the loose bed, Table 1", lambda: intruder_scene(0.5, 100.0, x_c=3 * R)))
    out.append(Case("intruder-in-bed", "intruder", "intruder started overlapping beads",
                    lambda: dict(intruder_scene(0.5, 100.0), intruder=dict(diameter=3 * D, density=RHO_P,
                                 position=[0.5 * 5 * 1.3 * D, 0.5 * 5 * 1.3 * D, 0.9e-3], velocity=0.5)),
                    expect="refused", refuse_key="intruder.position"))
    return out


INTRUDER_CASES: list = _intruder_cases()


def all_cases():
    return CASES + INTRUDER_CASES


# ------------------------------------------------------------------ running one case
class EnergyProbe:
    """Simulation hook: mechanical energy E (module docstring), the gas's work W on the beads."""

    def __init__(self, every_steps: int, gas: bool, scene):
        self.every_steps = every_steps
        self.gas = gas
        d = scene.derived
        self.k_n, self.wk_n = d["law_pp"].k_n, d["law_pw"].k_n
        dom = scene.data["domain"]
        self.box = np.asarray(dom["size"], dtype=np.float64)
        self.walls = [f in dom["walls"] for f in ("x-", "x+", "y-", "y+", "z-", "z+")]
        self.g = np.asarray(dom["gravity"], dtype=np.float64)
        self.E0 = None
        self.W = 0.0
        self.W_abs = 0.0
        self.x_prev = None
        self.rise = 0.0      # max (E - E0 - W), J
        self.last = 0.0      # E - E0 - W at the latest probe, J
        self.samples = 0
        self.e_scale0 = 0.0

    def energy(self, dem):
        """(E, pid-ordered x, mass, radius, kinetic energy) from the bead arrays (float64)."""
        n = dem.n[None]
        order = np.argsort(dem.pid.to_numpy()[:n], kind="stable")

        def get(f):
            return f.to_numpy()[:n][order].astype(np.float64)

        x, v, w, r, m = get(dem.x), get(dem.v), get(dem.w), get(dem.radius), get(dem.mass)
        ke = 0.5 * np.sum(m * np.sum(v * v, axis=1)) + 0.5 * np.sum(0.4 * m * r * r * np.sum(w * w, axis=1))
        pe = -np.sum(m * (x @ self.g))
        dx = x[:, None, :] - x[None, :, :]
        dist = np.sqrt(np.sum(dx * dx, axis=2))
        delta = np.triu(r[:, None] + r[None, :] - dist, k=1)
        el = 0.5 * self.k_n * np.sum(np.where(delta > 0, delta, 0.0) ** 2)
        for k, on in enumerate(self.walls):
            if on:
                axis, hi = k // 2, k % 2
                gap = self.box[axis] - x[:, axis] if hi else x[:, axis]
                dw = r - gap
                el += 0.5 * self.wk_n * np.sum(np.where(dw > 0, dw, 0.0) ** 2)
        body = dem.body
        if body is not None:  # the intruder's kinetic, gravitational and contact energy
            st = body.state()
            X, V, W = st["position"], st["velocity"], st["angular_velocity"]
            k_i = 0.5 * body.mass * float(V @ V) + 0.5 * body.inertia * float(W @ W)
            ke += k_i
            pe += -body.mass * float(X @ self.g)
            di = np.linalg.norm(x - X, axis=1)
            dl = r + body.radius - di
            el += 0.5 * self.k_n * np.sum(np.where(dl > 0, dl, 0.0) ** 2)
            for k, on in enumerate(self.walls):
                if on:
                    axis, hi = k // 2, k % 2
                    gap = self.box[axis] - X[axis] if hi else X[axis]
                    dw = body.radius - gap
                    el += 0.5 * self.wk_n * max(dw, 0.0) ** 2
            return float(ke + pe + el), x, m, r, float(ke), k_i, body.mass * float(-self.g[2]) * (X[2] - body.radius)
        return float(ke + pe + el), x, m, r, float(ke), 0.0, 0.0

    def __call__(self, sim):
        dem = sim.model.dem
        E, x, m, r, ke, _ke_i, pe_i = self.energy(dem)
        if self.gas:
            if self.x_prev is not None:
                n = dem.n[None]
                order = np.argsort(dem.pid.to_numpy()[:n], kind="stable")
                f = dem.f_ext.to_numpy()[:n][order].astype(np.float64)  # held over the flow step just ended
                dW = float(np.sum(f * (x - self.x_prev)))
                self.W += dW
                self.W_abs += abs(dW)
            self.x_prev = x
        if self.E0 is None:
            self.E0 = E
            gz = -float(self.g[2])
            self.e_scale0 = ke + float(np.sum(m * gz * (x[:, 2] - r))) + pe_i
        self.last = E - self.E0 - self.W
        self.rise = max(self.rise, self.last)
        self.samples += 1

    def finish(self, sim):
        pass

    @property
    def e_scale(self):
        return self.e_scale0 + self.W_abs


@dataclass
class Outcome:
    case: str
    group: str
    setting: str
    outcome: str          # "stable", "refused", "unstable", "failed" (a guard), "error" (anything else)
    detail: str = ""
    max_overlap: float = float("nan")   # fraction of the smaller diameter
    overlap_limit: float = float("nan")
    energy_drift: float = float("nan")  # max rise of E - E0 - W, fraction of E_scale (>= 0)
    energy_change: float = float("nan")  # E - E0 - W at the end, fraction of E_scale (< 0: dissipated)
    steps: int = 0
    steps_per_collision: float = float("nan")
    beads: int = 0
    wall_s: float = 0.0
    extra: dict = field(default_factory=dict)


def run_case(case: Case) -> Outcome:
    """Load, build (kernels shared: model.build(reuse=True)), start and run one case through the
    Simulation with its guards; classify the end. Never raises."""
    from dpib_taichi import model as model_mod
    from dpib_taichi.errors import RunFailure, SceneError
    from dpib_taichi.scene import toml_text
    from dpib_taichi.scene.load import load_scene
    from dpib_taichi.simulation import Simulation
    out = Outcome(case.name, case.group, case.setting, "error")
    t0 = time.perf_counter()
    try:
        data = case.scene()
        try:
            sc = load_scene(text=toml_text.dumps(copy.deepcopy(data)), name=data.get("name", case.name))
        except SceneError as exc:
            out.outcome, out.detail = "refused", "; ".join(exc.problems)
            return out
        d = sc.derived
        out.beads, out.steps_per_collision = int(d["n_beads"]), float(d["steps_per_collision"])
        out.overlap_limit = float(sc.data["contact"]["max_overlap"])
        m = model_mod.build(sc, reuse=True)
        m.start()
        gas = sc.has("fluid")
        probe = EnergyProbe(m.n_sub if gas else PROBE_STEPS, gas, sc)
        sim = Simulation(m, writer=None, quiet=True, progress=False, hooks=[probe])
        try:
            sim.run()
        except RunFailure as exc:
            out.outcome, out.detail = "failed", str(exc)
            return out
        finally:
            out.steps = int(m.step_index)
            out.max_overlap = float(m.dem.max_overlap[None])
        probe(sim)  # the end state (the run's last step may fall between probes)
        out.energy_drift = probe.rise / probe.e_scale
        out.energy_change = probe.last / probe.e_scale
        out.extra = dict(E0=probe.E0, W=probe.W, e_scale=probe.e_scale, samples=probe.samples,
                         compile_s=sim.compile_seconds, run_wall_s=sim.wall_seconds)
        problems = []
        if not out.max_overlap < out.overlap_limit:
            problems.append(f"max overlap {out.max_overlap:.3g} >= limit {out.overlap_limit:g}")
        if not out.energy_drift <= ENERGY_MARGIN:
            problems.append(f"energy rose by {out.energy_drift:.3g} of E_scale (margin {ENERGY_MARGIN:g})")
        out.outcome = "unstable" if problems else "stable"
        out.detail = "; ".join(problems)
        return out
    except Exception as exc:  # noqa: BLE001 - classified, reported with its traceback
        out.outcome, out.detail = "error", f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}"
        return out
    finally:
        out.wall_s = time.perf_counter() - t0
