"""The intruder: a rigid sphere (Xu et al. 2013, section 2.3; docs/numerics.md, "Intruder").

Equations (SI units)
--------------------
::

    m dV/dt = m g + F_contact + F_fluid,        dX/dt = V
    I dOmega/dt = T_contact + T_fluid,
    m = rho_I pi D^3 / 6,   I = (2/5) m (D/2)^2

X: centre (m); V: velocity (m/s); Omega: angular velocity (rad/s); g: gravity (m/s^2);
F_contact, T_contact: the sum of the bead (and wall) contacts on the intruder, N and N m,
written by the DEM coupler into :attr:`f_contact`, :attr:`t_contact`; F_fluid, T_fluid: the gas
force and torque (immersed-boundary reaction plus the rigid-body internal-fluid term and
buoyancy), written by :class:`dpib_taichi.coupling.ib.IBCoupler` into :attr:`f_fluid`,
:attr:`t_fluid`. Torques are about the centre X. A sphere's orientation does not enter the
dynamics (nor the IB markers, which are an isotropic lattice), so no orientation is kept.

Modes
-----
* ``"free"``: the equations above.
* ``"fixed"``: V = Omega = 0 for ever, X constant (forces are still recorded).
* ``"prescribed"``: V and Omega constant (the values given), X advances by V t.

Integrator: velocity Verlet (kick-drift-kick), the same scheme as the beads
(physics/dem/integration.py), so the intruder can be advanced in lockstep with the DEM substeps::

    V^{n+1/2} = V^n + (dt/2) A^n,       X^{n+1} = X^n + dt V^{n+1/2}     (kick_drift)
    [caller: F_contact^{n+1} from X^{n+1}, V^{n+1/2}]
    V^{n+1}   = V^{n+1/2} + (dt/2) A^{n+1}                               (kick)
    A = g + (F_contact + F_fluid)/m,    Omega likewise with (T_contact + T_fluid)/I.

Second order for forces that depend on position only; the dashpot sees the half-step velocity
(first order in the damping, as for the beads). :meth:`advance` is kick_drift + kick with the
forces held, i.e. exact for constant forces (a flight with gas and contact forces frozen).
F_fluid is held over a flow step (it is computed once per flow step), like the bead drag.

The state lives in 0-d Taichi fields, so the DEM coupler can read X, V, Omega and write the
contact sums on the device without host round trips. kick_drift also sets the predicted
velocities vp = V^{n+1/2} + (dt/2) A^n (wp likewise), which the contact dashpots use (the beads'
rule, physics/dem/laws.py). Mass, inertia, radius and mode are run-time values (0-d fields), so
one compiled instance serves any intruder (:meth:`configure`).
"""
import math

import numpy as np
import taichi as ti

from ..constants import GRAVITY
from .layout import INTRUDER_STATE, allocate, intruder_fields

MODES = ("free", "fixed", "prescribed")


def sphere_mass(diameter: float, density: float) -> float:
    """m = rho pi D^3 / 6, kg."""
    return density * math.pi * diameter ** 3 / 6.0


def sphere_inertia(diameter: float, density: float) -> float:
    """I = (2/5) m (D/2)^2, kg m^2 (solid sphere about a diameter)."""
    return 0.4 * sphere_mass(diameter, density) * (0.5 * diameter) ** 2


def _vec3(name, value):
    a = np.asarray(value, dtype=float).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"intruder {name} = {value!r}: need three finite numbers")
    return a


@ti.data_oriented
class Intruder:
    """Rigid sphere state (0-d fields) and its integrator.

    diameter D (m) and density rho_I (kg/m^3), both > 0; position X (m); velocity V (m/s);
    angular_velocity Omega (rad/s); mode: "free" | "fixed" | "prescribed"; gravity g (m/s^2).
    Fields (all 0-d): x, v, w (state: X, V, Omega); vp, wp (velocities predicted at the end of the step,
    for the dashpots); f_contact, t_contact (written by the DEM, zero until then); f_fluid,
    t_fluid (written by the IB coupler); radius_f, inv_mass, inv_inertia, mode_f (run-time
    parameters, set by :meth:`configure`); packed, the STATE_FIELDS side by side, so that the
    host reads the whole state and the forces in one transfer (:meth:`state`, a guard or an
    output row: one read of device memory, not one per component).
    """

    def __init__(self, diameter: float, density: float, position, velocity=(0.0, 0.0, 0.0),
                 angular_velocity=(0.0, 0.0, 0.0), mode: str = "free",
                 gravity=GRAVITY):
        allocate(self, intruder_fields())
        self.configure(diameter, density, mode, gravity)
        self.set_state(position, velocity, angular_velocity)

    def configure(self, diameter: float, density: float, mode: str = "free",
                  gravity=GRAVITY):
        """Set D, rho_I, the mode and g (forces and state are left as they are)."""
        if not (diameter > 0.0 and density > 0.0):
            raise ValueError(f"intruder diameter = {diameter}, density = {density}: "
                             "both must be > 0")
        if mode not in MODES:
            raise ValueError(f"intruder mode = {mode!r} is not one of {', '.join(MODES)}")
        self.diameter = float(diameter)
        self.radius = 0.5 * self.diameter
        self.density = float(density)
        self.volume = math.pi * self.diameter ** 3 / 6.0
        self.mass = sphere_mass(diameter, density)
        self.inertia = sphere_inertia(diameter, density)
        self.mode = mode
        self.gravity = tuple(float(g) for g in _vec3("gravity", gravity))
        self.g[None] = list(self.gravity)
        self.radius_f[None] = self.radius
        self.inv_mass[None] = 1.0 / self.mass
        self.inv_inertia[None] = 1.0 / self.inertia
        self.mode_f[None] = MODES.index(mode)

    # ------------------------------------------------------------ host side
    def set_state(self, position, velocity=(0.0, 0.0, 0.0), angular_velocity=(0.0, 0.0, 0.0)):
        """Set X, V, Omega (a fixed intruder keeps V = Omega = 0 whatever is given); forces
        are cleared and vp, wp = V, Omega."""
        x = _vec3("position", position)
        v = _vec3("velocity", velocity)
        w = _vec3("angular_velocity", angular_velocity)
        if self.mode == "fixed":
            v, w = np.zeros(3), np.zeros(3)
        self.x[None] = x.tolist()
        self.v[None] = v.tolist()
        self.w[None] = w.tolist()
        self.vp[None] = v.tolist()
        self.wp[None] = w.tolist()
        for f in (self.f_contact, self.t_contact, self.f_fluid, self.t_fluid):
            f[None] = [0.0, 0.0, 0.0]

    STATE_FIELDS = INTRUDER_STATE

    @ti.kernel
    def _pack(self):
        """packed[k] = the k-th of STATE_FIELDS. Reads them; writes packed."""
        for k in ti.static(range(len(self.STATE_FIELDS))):
            self.packed[k] = ti.static(getattr(self, self.STATE_FIELDS[k]))[None]

    def _read(self) -> dict:
        """The STATE_FIELDS as numpy 3-vectors (float64), in one read of device memory."""
        self._pack()
        a = self.packed.to_numpy().astype(float)
        return {k: a[i].copy() for i, k in enumerate(self.STATE_FIELDS)}

    def state(self) -> dict:
        """Host copy (numpy 3-vectors) of the state and the last forces (one device read)."""
        r = self._read()
        return {"position": r["x"], "velocity": r["v"], "angular_velocity": r["w"],
                "force_contact": r["f_contact"], "torque_contact": r["t_contact"],
                "force_fluid": r["f_fluid"], "torque_fluid": r["t_fluid"]}

    def checkpoint(self) -> dict:
        """Every field needed to resume bit for bit, as numpy arrays keyed by field name."""
        return self._read()

    def restore(self, st: dict):
        for k in self.STATE_FIELDS:
            getattr(self, k)[None] = np.asarray(st[k], dtype=float).tolist()

    # ------------------------------------------------------------ integration
    @ti.func
    def _kick(self, dt):
        """Half kick (free mode only); returns the velocity increments."""
        dv = ti.Vector([0.0, 0.0, 0.0])
        dw = ti.Vector([0.0, 0.0, 0.0])
        if self.mode_f[None] == 0:
            a = self.g[None] + (self.f_contact[None] + self.f_fluid[None]) * self.inv_mass[None]
            al = (self.t_contact[None] + self.t_fluid[None]) * self.inv_inertia[None]
            dv = 0.5 * dt * a
            dw = 0.5 * dt * al
            self.v[None] += dv
            self.w[None] += dw
        return dv, dw

    @ti.func
    def _drift(self, dt):
        if self.mode_f[None] != 1:
            self.x[None] += dt * self.v[None]

    @ti.func
    def _kick_drift(self, dt):
        dv, dw = self._kick(dt)
        self._drift(dt)
        self.vp[None] = self.v[None] + dv
        self.wp[None] = self.w[None] + dw

    @ti.kernel
    def kick_drift(self, dt: float):
        """V += (dt/2) A, Omega += (dt/2) alpha (free only); X += dt V (free, prescribed);
        vp = V + (dt/2) A, wp likewise. Reads f_contact, t_contact, f_fluid, t_fluid, v, w;
        writes v, w, x, vp, wp. (The DEM's force kernel takes the same steps after the intruder's
        contact sum when it runs fused: DEM.advance.)"""
        self._kick_drift(dt)

    @ti.kernel
    def kick(self, dt: float):
        """Second half kick with the forces at the new position (free only).
        Reads f_contact, t_contact, f_fluid, t_fluid; writes v, w."""
        self._kick(dt)

    @ti.kernel
    def advance(self, dt: float):
        """kick_drift + kick with the forces held over dt. Reads/writes as both."""
        self._kick(dt)
        self._drift(dt)
        self._kick(dt)
        self.vp[None] = self.v[None]
        self.wp[None] = self.w[None]
