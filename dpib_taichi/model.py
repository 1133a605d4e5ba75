"""The Model: owns the state and the physics modules and exposes one time step.

Modules are built only when the scene has their section: the DEM always; with
[fluid], the MAC Grid, the FlowSolver (gas momentum + continuity) and the
Exchange (voidage and drag, the only code touching beads and gas). Nothing is
allocated or compiled for physics a scene omits.

Step order. The clock counts DEM steps dt; a flow step dt_f = n_sub dt starts at
every step index that is a multiple of n_sub:
    [every reorder_steps steps] reorder beads by cell (locality; the DEM's bits unchanged)
    [flow step, at t^n with the beads at t^n]
        1. eps_old <- eps; eps <- voidage of the beads (CIC);
           continuity sees d(eps)/dt over the previous flow step (lagged by one)
        2. interpolate u^n, eps, grad p^n to the beads; beta_a = 6 pi mu R F(Re, eps);
           spread beta_f and bv_f (the semi-implicit drag source bv - beta u)
        3. gas predictor (drag implicit) and projection -> u^{n+1}, p^{n+1}
        4. interpolate u^{n+1}, grad p^{n+1}; F_d = beta_a (u - v_a) with the same beta_a,
           F_p = -V_a grad p: f_ext, held over the substeps (momentum exchanged exactly:
           the beads receive minus what the gas received)
    DEM step: kick-drift -> [list rebuild] -> forces (contacts, walls, gravity, f_ext) with the kick

With [intruder] (physics/intruder.py, coupling/ib.py) the intruder advances in lockstep with
the beads inside the DEM step (its kick-drift after the beads', its bead and wall contacts
summed after the bead forces, then its kick, in the same launch), and with [fluid] step 3 is the
immersed-boundary step instead: predict, n_md forcing passes (each force, spread,
re-predict), project, then F_fluid (the IB reaction plus the internal-fluid term and
buoyancy), held over the substeps like the bead drag. Without [intruder] none of this is
allocated or compiled.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .physics.dem.layout import dem_capacities
from .physics.dem.solver import DEM
from .scene.load import Scene

_cache: dict = {}  # reused DEMs, gases and IBs (build(reuse=True)) of backend generation _cache_gen
_cache_gen = [0]


def _reusable() -> dict:
    """The reuse cache, emptied when Taichi was re-initialised since it was filled (the fields
    of its instances died with the old Taichi program)."""
    from . import backend
    if _cache_gen[0] != backend.generation():
        _cache.clear()
        _cache_gen[0] = backend.generation()
    return _cache


@dataclass
class Gas:
    """The gas of a scene with [fluid]: the MAC grid with its fields (u, v, w, p, eps, ...),
    the FlowSolver (gas momentum and continuity) and the Exchange (voidage and drag: the only
    code that touches beads and gas)."""
    grid: object
    flow: object
    exchange: object


def _pow2(n: int, lo: int) -> int:
    p = lo
    while p < n:
        p *= 2
    return p


class Model:
    """Beads (DEM) and, with [fluid], the gas for one scene; ``step()`` advances by one DEM step."""

    def __init__(self, scene: Scene, dem: DEM, gas=None, ib=None):
        self.scene = scene
        self.dem = dem
        self.gas = gas  # a Gas, or None without [fluid]
        self.body = dem.body  # the Intruder or None
        self.ib = ib  # the IBCoupler (intruder and gas) or None
        self.n_sub = int(scene.derived.get("n_sub", 1))
        self.fixed = bool(scene.data["particles"]["fixed"])
        self.last_solve = (0, 0.0)
        d = scene.derived
        self.dt = float(d["dt"])
        self.reorder_steps = int(scene.data["time"]["reorder_steps"])
        dem.configure(scene.data["domain"]["size"], scene.data["domain"]["walls"],
                      scene.data["domain"]["gravity"], d["law_pp"], d["law_pw"], d["d_max"], d_min=d["d_min"],
                      fixed=scene.data["particles"]["fixed"],
                      overlap_limit=scene.data["contact"]["max_overlap"],
                      periodic=scene.data["domain"]["periodic"])
        if self.body is not None:
            i = scene.data["intruder"]
            self.body.configure(i["diameter"], i["density"], i["mode"], scene.data["domain"]["gravity"])
        self.step_index = 0

    def start(self):
        """Fresh start: load the scene's beads and evaluate the first forces."""
        b = self.scene.beads
        if b is None:
            from .errors import RunFailure
            raise RunFailure("the scene's beads are not placed: load it with place=True (particles.prepare: "
                             "the bed must be prepared first, as `dpib run` does)")
        self.dem.load(b.position, b.velocity, b.angular_velocity, b.radius,
                      density=self.scene.data["particles"]["density"])
        if self.body is not None:
            i = self.scene.data["intruder"]
            self.body.set_state(self.scene.derived["intruder_position"], i["velocity"], i["angular_velocity"])
        if self.ib is not None:
            self.ib.reset_history()
        if self.gas is not None:
            gas = self.gas
            gas.exchange.voidage()
            gas.grid.eps_old.copy_from(gas.grid.eps)
            gas.grid.eps_u.copy_from(gas.grid.eps)
            gas.flow.set_uniform(t=0.0)
        self.dem.prime(self.dt)
        self.step_index = 0

    def flow_step(self):
        """Steps 1-4 of the module docstring; a pressure solve that misses its tolerance stops the run."""
        from .errors import RunFailure
        from .physics.fluid.pressure import SolverNotConverged
        flow, exch = self.gas.flow, self.gas.exchange
        exch.roll_voidage()  # eps_old <- eps, eps <- the beads' voidage
        exch.couple()
        try:
            if self.ib is not None:
                self.ib.step(self.n_sub * self.dt, self.time, sync=False)
                self.last_solve = self.ib.last_solve
            else:
                self.last_solve = flow.step(self.n_sub * self.dt, self.time)
        except SolverNotConverged as exc:
            raise RunFailure(f"{exc} (fluid.tolerance = {flow.tol:g}, fluid.max_iterations = {flow.max_iter}) "
                             f"in the flow step at step {self.step_index}, t = {self.time:.6g} s") from None
        exch.gas_forces()  # interpolate + drag_frozen

    def step(self):
        moves = not self.fixed or self.body is not None  # a fixed bed alone never moves: no DEM work
        if moves:
            self._reorder_if_due()
        if self.gas is not None and self.step_index % self.n_sub == 0:
            self.flow_step()
        if moves:
            self.dem.step(self.dt)
        self.step_index += 1

    def advance(self, k: int):
        """k steps of step(). With moving beads, the DEM steps between two events (a reorder, a
        flow step, the end) run fused (DEM.advance: the same bits, one sweep of the beads and
        some launches fewer per step); a flow step reads the beads and the intruder only at a
        step boundary, where each fused run ends, and the gas forces it leaves (f_ext, the
        intruder's f_fluid) are held over its substeps either way. The state inside a fused
        run is not a step boundary, so nothing may read it."""
        if self.fixed:
            for _ in range(k):
                self.step()
            return
        end = self.step_index + k
        r = self.reorder_steps
        gas = self.gas is not None
        while self.step_index < end:
            s = self.step_index
            self._reorder_if_due()
            stop = min(end, (s // r + 1) * r) if r else end
            if gas:
                if s % self.n_sub == 0:
                    self.flow_step()
                stop = min(stop, (s // self.n_sub + 1) * self.n_sub)
            self.dem.advance(self.dt, stop - s)
            self.step_index = stop

    def _reorder_if_due(self):
        """At a step start that is a multiple of reorder_steps (not the first), beads into cell order."""
        s, r = self.step_index, self.reorder_steps
        if r and s % r == 0 and s > 0:
            self.dem.bin()  # the permutation from the current positions only: the same after a resume
            self.dem.reorder()

    @property
    def time(self) -> float:
        return self.step_index * self.dt

    GAS_FIELDS = ("u", "v", "w", "p", "eps", "eps_old")

    def state(self) -> dict:
        st = self.dem.state()
        st["step"] = np.int64(self.step_index)
        if self.gas is not None:
            grid = self.gas.grid
            for k in self.GAS_FIELDS:
                st[f"gas_{k}"] = getattr(grid, k).to_numpy()
        if self.ib is not None:
            st.update({f"ib_{k}": v for k, v in self.ib.checkpoint().items()})
        return st

    def set_state(self, st: dict):
        self.dem.set_state(st)
        self.step_index = int(st["step"])
        if self.gas is not None:
            grid = self.gas.grid
            for k in self.GAS_FIELDS:
                getattr(grid, k).from_numpy(st[f"gas_{k}"])
            # between flow steps eps_u (the eps u's momentum is counted with) equals eps_old: the
            # flow step that produced u set it so, and eps_old rolls only at the next flow step
            grid.eps_u.copy_from(grid.eps_old)
        if self.ib is not None:
            self.ib.restore({k[3:]: v for k, v in st.items() if k.startswith("ib_")})
        self.dem.rebuild_lists()  # lists for the restored x (forces come from the checkpoint)


def build(scene: Scene, reuse: bool = False) -> Model:
    """Allocate (or, with reuse, take a cached compatible) DEM and wrap it in a Model.

    reuse rounds capacities up to powers of two and keeps the instances in
    this process, so tests share compiled kernels across scenes.
    """
    d = scene.derived
    n = d["n_beads"]
    slots = scene.data["contact"]["slots"]
    capacity, cells = dem_capacities(n, d["cells"])  # the sizes the memory estimate counts
    fluid = scene.has("fluid")
    intruder = scene.has("intruder")
    periodic = bool(scene.data["domain"]["periodic"])
    if reuse:
        key = (_pow2(n, 256), _pow2(cells, 4096), slots, fluid, intruder, periodic)
        dem = _reusable().get(key)
        if dem is None:
            dem = _cache[key] = DEM(key[0], key[1], slots, ext_force=fluid, body=_new_body(scene),
                                    periodic=periodic)
    else:
        dem = DEM(capacity, cells, slots, ext_force=fluid, body=_new_body(scene), periodic=periodic)
    gas = ib = None
    if fluid:
        gas = _build_gas(scene, dem, reuse)
        if intruder:
            ib = _build_ib(scene, dem, gas, reuse)
    return Model(scene, dem, gas, ib)


def _new_body(scene: Scene):
    """The Intruder for a scene with [intruder] (configured again by the Model), else None."""
    if not scene.has("intruder"):
        return None
    from .physics.intruder import Intruder
    i = scene.data["intruder"]
    return Intruder(i["diameter"], i["density"], scene.derived["intruder_position"], mode=i["mode"],
                    gravity=scene.data["domain"]["gravity"])


def _build_ib(scene: Scene, dem: DEM, gas: Gas, reuse: bool):
    """The IBCoupler for the intruder on the scene's grid (its marker set depends on D/h)."""
    from .coupling.ib import IBCoupler
    i = scene.data["intruder"]
    grid, flow = gas.grid, gas.flow
    key = ("ib", id(grid), id(dem.body), i["diameter"], i["forcing_iterations"], i["retraction"])
    if reuse and key in _cache:
        return _cache[key]
    dem.body.configure(i["diameter"], i["density"], i["mode"], scene.data["domain"]["gravity"])
    ib = IBCoupler(grid, flow, dem.body, n_md=i["forcing_iterations"], retraction=i["retraction"])
    if reuse:
        _cache[key] = ib
    return ib


def _build_gas(scene: Scene, dem: DEM, reuse: bool) -> Gas:
    """The Gas (Grid, FlowSolver and Exchange) for the scene's [fluid] section (cached per grid with reuse)."""
    from .coupling.exchange import Exchange
    from .physics.fluid.flow import FlowSolver
    from .physics.fluid.grid import Grid
    f = scene.data["fluid"]
    dom = scene.data["domain"]
    ramp = f["inflow_velocity"]
    inflow = None if (isinstance(ramp, float) and ramp == 0.0) else ramp
    ib = scene.has("intruder")
    key = ("gas", id(dem), tuple(f["cells"]), tuple(dom["size"]), tuple(dom["walls"]), tuple(dom["periodic"]),
           inflow is None, f["solver"], f["side_walls"], ib)
    if reuse and key in _cache:
        gas = _cache[key]
        flow = gas.flow
        flow.rho, flow.mu, flow.gravity = f["density"], f["viscosity"], tuple(dom["gravity"])
        flow.inflow, flow.tol, flow.max_iter = inflow, f["tolerance"], f["max_iterations"]
        gas.exchange.set_gas(f["density"], f["viscosity"], f["eps_min"])
        return gas
    grid = Grid(f["cells"], dom["size"], ib=ib, periodic=dom["periodic"])
    flow = FlowSolver(grid, f["density"], f["viscosity"], gravity=dom["gravity"], walls=dom["walls"],
                      inflow=inflow, solver=f["solver"], tol=f["tolerance"], max_iter=f["max_iterations"],
                      free_slip=f["side_walls"] == "free-slip")
    gas = Gas(grid, flow, Exchange(dem, grid, f["density"], f["viscosity"], f["eps_min"]))
    if reuse:
        _cache[key] = gas
    return gas
