"""Bead state of the DEM: the per-bead fields, loading a bead set, reading it back, the
checkpoint (state, set_state) and the reorder of the beads into cell order.

Beads are stored by memory index i < n; the persistent id pid[i] names a bead for its whole run
(the neighbour order, the history slots and every output go by pid). Placed side by side is
what the pair loop reads of a partner: (x, R) for every listed pair, (v, w, vp, wp) for a
contact (96 bytes: two cache lines). A bead taken out of the run (park_escaped) has mass 0 and
inv_mass = inv_inertia = 0.

Checkpoint. state() returns everything needed to resume bit for bit: the memory order is kept
(x, v, w, f, t, radius, mass, pid, vp, wp, f_ext by memory index), the history by pid (the
contact slots per owner, the wall and intruder history per bead) and the intruder's state
(keys intruder_*); set_state() writes it back, after which the lists are rebuilt from the slots.

Reorder. reorder() permutes the beads into the order of the last bin() (new k <- old
cell_list[k]: by cell, each cell by pid); the history in the lists goes to the slots first
(they are by pid and do not move), and the lists, which hold memory indices, are rebuilt at
the next step. The DEM's bits do not depend on the memory order.

Fields: x, radius, v, w, vp, wp (vp, wp: velocities predicted at t^{n+1} for the dashpots),
inv_mass, pid, f, t, mass, inv_inertia, f_ext (with ext_force), n; tmp_v, tmp_s, tmp_i, perm
(reorder scratch). permute reads cell_list; writes perm, x, v, w, f, t, radius, mass, inv_mass,
inv_inertia, pid, wall_dt, wall_mask (and f_ext, int_dt), rebuild.
"""

import numpy as np
import taichi as ti
from taichi.lang.util import to_numpy_type

from ..layout import allocate, put
from . import layout
from .constants import REBUILD_ASKED


def nonzero_rows(a: np.ndarray) -> tuple:
    """(indices int32, rows) of the rows of an (n, 3) history array that are not zero: the
    bead-intruder histories held."""
    on = np.any(a != 0.0, axis=1)
    return np.flatnonzero(on).astype(np.int32), a[on]


def from_full_layout(ck: dict) -> dict:
    """A checkpoint of the earlier layout, which held every history slot of every bead
    (hist_pid (n, S), hist_dt (n, S, 3), wall_dt (n, 6, 3), int_dt (n, 3), all by pid), in the
    layout of :meth:`BeadState.state` (the held entries only); any other checkpoint as it is.
    So a run checkpointed by the earlier version resumes under this one."""
    if "hist_pid" not in ck or "hist_pid_held" in ck:
        return ck
    ck = dict(ck)
    hist_n = np.asarray(ck["hist_n"])
    hist_pid, hist_dt = ck.pop("hist_pid"), ck.pop("hist_dt")
    used = np.arange(hist_pid.shape[1])[None, :] < hist_n[:, None]
    ck["hist_pid_held"], ck["hist_dt_held"] = hist_pid[used].astype(np.int32), hist_dt[used]
    wall_dt = ck.pop("wall_dt")
    held = np.any(wall_dt != 0.0, axis=2)
    ck["wall_held"], ck["wall_dt_held"] = np.argwhere(held).astype(np.int32), wall_dt[held]
    if "int_dt" in ck:
        ck["int_held"], ck["int_dt_held"] = nonzero_rows(ck.pop("int_dt"))
    return ck


class BeadState:
    """The bead fields of the DEM and their input and output (a part of :class:`~.solver.DEM`)."""

    def _alloc_state(self, N):
        allocate(self, layout.state_fields(N, self.has_ext))

    def load(self, position, velocity, angular_velocity, radius, density=None, mass=None, pid=None):
        """Copy a bead set in (numpy, SI); history cleared; pid defaults to 0..n-1."""
        n = int(radius.shape[0])
        if n > self.capacity:
            raise ValueError(f"{n} beads exceed the capacity {self.capacity}")
        if mass is None:
            mass = density * 4.0 / 3.0 * np.pi * radius ** 3
        if pid is None:
            pid = np.arange(n, dtype=np.int32)
        self.n[None] = n
        pad = self.capacity - n
        z3 = np.zeros((pad, 3))
        put(self.x, np.concatenate([position, z3]))
        put(self.v, np.concatenate([velocity, z3]))
        put(self.w, np.concatenate([angular_velocity, z3]))
        r = np.concatenate([radius, np.ones(pad)])
        m = np.concatenate([mass, np.ones(pad)])
        put(self.radius, r)
        put(self.mass, m)
        taken = m <= 0.0  # beads taken out of the run (park_escaped): no inertia, no response
        with np.errstate(divide="ignore"):
            put(self.inv_mass, np.where(taken, 0.0, 1.0 / m))
            put(self.inv_inertia, np.where(taken, 0.0, 1.0 / (0.4 * m * r * r)))
        put(self.pid, np.concatenate([pid, np.arange(n, self.capacity)]).astype(np.int32))
        self.f.fill(0)
        self.t.fill(0)
        self.hist_n.fill(0)
        self.hist_pid.fill(-1)
        self.hist_dt.fill(0)
        self.hist_in_lists = False  # the lists are built from the slots (rebuild_lists)
        self.wall_dt.fill(0)
        self.wall_mask.fill(0)
        if self.has_ext:
            self.f_ext.fill(0)
        self.n_escaped[None] = 0
        if self.body is not None:
            self.int_dt.fill(0)
            self.c_on.fill(0)
            self.int_wall_dt.fill(0)
            self.int_overlap[None] = 0.0
        self.clear_flags()
        self.max_overlap[None] = 0.0

    def arrays(self, by_pid: bool = True) -> dict:
        """Bead state as numpy arrays (SI), in pid order unless by_pid is False."""
        n = self.n[None]
        out = dict(position=self.x.to_numpy()[:n], velocity=self.v.to_numpy()[:n],
                   angular_velocity=self.w.to_numpy()[:n], radius=self.radius.to_numpy()[:n])
        if by_pid:
            order = np.argsort(self.pid.to_numpy()[:n], kind="stable")
            out = {k: v[order] for k, v in out.items()}
        return out

    def state(self) -> dict:
        """Everything needed to resume bit for bit (memory order kept), the contact histories
        only where they are held: the slots in use of each owner (hist_n[p] of them, owner by
        owner, slot by slot: hist_pid_held, hist_dt_held), and the (pid, wall) pairs and pids
        with a nonzero wall or intruder history (wall_held, wall_dt_held, int_held, int_dt_held).
        A slot past hist_n and a zero history are what set_state restores them as, and no kernel
        reads the one or tells the other from an absent contact."""
        self.sync_history()
        n = self.n[None]
        pid = self.pid.to_numpy()[:n]

        def by_pid(a):
            out = np.empty_like(a)
            out[pid] = a
            return out

        hist_n = self.hist_n.to_numpy()[:n]
        hist_pid_held, hist_dt_held = self._held_slots(hist_n)
        wall_held, wall_dt_held = self._held_walls(n, pid)
        st = dict(x=self.x.to_numpy()[:n], v=self.v.to_numpy()[:n], w=self.w.to_numpy()[:n],
                  f=self.f.to_numpy()[:n], t=self.t.to_numpy()[:n], radius=self.radius.to_numpy()[:n],
                  mass=self.mass.to_numpy()[:n], pid=pid, hist_n=hist_n,
                  hist_pid_held=hist_pid_held, hist_dt_held=hist_dt_held,
                  wall_held=wall_held, wall_dt_held=wall_dt_held,
                  vp=self.vp.to_numpy()[:n], wp=self.wp.to_numpy()[:n],
                  max_overlap=np.float64(self.max_overlap[None]), n_escaped=np.int64(self.n_escaped[None]))
        if self.has_ext:
            st["f_ext"] = self.f_ext.to_numpy()[:n]
        if self.body is not None:
            st["int_held"], st["int_dt_held"] = nonzero_rows(by_pid(self.int_dt.to_numpy()[:n]))
            st["int_wall_dt"] = self.int_wall_dt.to_numpy()
            st["int_overlap"] = np.float64(self.int_overlap[None])
            for k, v in self.body.checkpoint().items():
                st[f"intruder_{k}"] = v
        return st

    def _held_slots(self, hist_n: np.ndarray):
        """The slots in use (hist_pid_held (H,), hist_dt_held (H, 3)), owner by owner, gathered
        on the device: the host never holds the (n, S, 3) slot array (0.8 GB at 2.16 M beads)."""
        off = np.concatenate([[0], np.cumsum(hist_n, dtype=np.int64)])
        H = int(off[-1])
        if H == 0:
            return np.zeros(0, np.int32), np.zeros((0, 3), to_numpy_type(self.hist_dt.dtype))
        off_d = ti.ndarray(ti.i64, off.shape[0])
        off_d.from_numpy(off)
        hp_d = ti.ndarray(ti.i32, H)
        hd_d = ti.Vector.ndarray(3, self.hist_dt.dtype, H)
        self._gather_slots(off_d, hp_d, hd_d)
        return hp_d.to_numpy(), hd_d.to_numpy()

    @ti.kernel
    def _gather_slots(self, off: ti.types.ndarray(), hp: ti.types.ndarray(), hd: ti.types.ndarray()):
        """hp[off[p] + u] = hist_pid[p, u], hd[...] = hist_dt[p, u] for u < hist_n[p].
        Reads hist_n, hist_pid, hist_dt; writes hp, hd."""
        for p in range(self.n[None]):
            o = off[p]
            for u in range(self.hist_n[p]):
                hp[o + u] = self.hist_pid[p, u]
                hd[o + u] = self.hist_dt[p, u]

    def _held_walls(self, n: int, pid: np.ndarray):
        """The bead-wall histories held ((W, 2) int32 (pid, face), (W, 3)), by pid then face:
        the faces wall_mask marks, gathered on the device, the zero ones dropped."""
        mask = self.wall_mask.to_numpy()[:n]
        count = (((mask[:, None] >> np.arange(6, dtype=np.int32)) & 1).astype(np.int8)).sum(axis=1)
        off = np.concatenate([[0], np.cumsum(count)])
        W = int(off[-1])
        if W == 0:
            return np.zeros((0, 2), np.int32), np.zeros((0, 3), to_numpy_type(self.wall_dt.dtype))
        off_d = ti.ndarray(ti.i64, off.shape[0])
        off_d.from_numpy(off)
        face_d = ti.ndarray(ti.i32, W)
        dt_d = ti.Vector.ndarray(3, self.wall_dt.dtype, W)
        self._gather_walls(off_d, face_d, dt_d)
        idx = np.repeat(np.arange(n), count)
        held = np.stack([pid[idx], face_d.to_numpy()], axis=1).astype(np.int32)
        dts = dt_d.to_numpy()
        keep = np.any(dts != 0.0, axis=1)
        held, dts = held[keep], dts[keep]
        order = np.lexsort((held[:, 1], held[:, 0]))
        return held[order], dts[order]

    @ti.kernel
    def _gather_walls(self, off: ti.types.ndarray(), face: ti.types.ndarray(), dt: ti.types.ndarray()):
        """The faces wl whose bit is set in wall_mask[i], in face order, at off[i]: face, wall_dt.
        Reads wall_mask, wall_dt; writes face, dt."""
        for i in range(self.n[None]):
            k = off[i]
            for wl in range(6):
                if (self.wall_mask[i] >> wl) & 1:
                    face[k] = wl
                    dt[k] = self.wall_dt[i, wl]
                    k += 1

    def set_state(self, st: dict):
        """Restore a state() dict (the lists are rebuilt from its slots at the next build)."""
        n = int(st["radius"].shape[0])
        self.load(st["x"], st["v"], st["w"], st["radius"], mass=st["mass"], pid=st["pid"])
        pad = self.capacity - n

        def padded(a, fill=0):
            shape = (pad,) + a.shape[1:]
            return np.concatenate([a, np.full(shape, fill, dtype=a.dtype)])

        put(self.f, padded(st["f"]))
        put(self.t, padded(st["t"]))
        hist_n = np.asarray(st["hist_n"], dtype=np.int32)
        if n and int(hist_n.max()) > self.slots:
            raise ValueError(f"checkpoint holds {int(hist_n.max())} contacts of one bead, this model has "
                             f"{self.slots} history slots")
        put(self.hist_n, padded(hist_n))
        used = np.arange(self.slots)[None, :] < hist_n[:, None]
        hist_pid = np.full((n, self.slots), -1, dtype=np.int32)
        hist_pid[used] = st["hist_pid_held"]
        hist_dt = np.zeros((n, self.slots, 3), dtype=st["hist_dt_held"].dtype)
        hist_dt[used] = st["hist_dt_held"]
        put(self.hist_pid, padded(hist_pid, -1))
        put(self.hist_dt, padded(hist_dt))
        pid = np.asarray(st["pid"])
        held = np.asarray(st["wall_held"]).reshape(-1, 2)
        wall_by_pid = np.zeros((n, 6, 3), dtype=st["wall_dt_held"].dtype)
        wall_by_pid[held[:, 0], held[:, 1]] = st["wall_dt_held"]
        wall_dt = wall_by_pid[pid]  # by pid in the checkpoint, by memory index here
        put(self.wall_dt, padded(wall_dt))
        held = np.any(wall_dt != 0.0, axis=2)  # (n, 6): which walls hold history
        put(self.wall_mask, padded((held * (1 << np.arange(6))).sum(axis=1).astype(np.int32)))
        put(self.vp, padded(st["vp"]))
        put(self.wp, padded(st["wp"]))
        self.max_overlap[None] = float(st["max_overlap"])
        self.n_escaped[None] = int(st["n_escaped"])
        if self.has_ext:
            put(self.f_ext, padded(st["f_ext"]))
        if self.body is not None:
            int_dt = np.zeros((n, 3), dtype=st["int_dt_held"].dtype)
            int_dt[np.asarray(st["int_held"])] = st["int_dt_held"]
            put(self.int_dt, padded(int_dt[pid]))
            put(self.int_wall_dt, st["int_wall_dt"])
            self.int_overlap[None] = float(st["int_overlap"])
            self.body.restore({k[len("intruder_"):]: v for k, v in st.items() if k.startswith("intruder_")})

    def reorder(self):
        """Permute the beads into cell order (new k <- old cell_list[k], from the last bin()).

        The history held in the lists goes to the slots (by pid) first; the lists are then
        stale and the next step rebuilds them.
        """
        self.sync_history()
        self.hist_in_lists = False
        self.permute()

    @ti.func
    def _permute(self, a: ti.template(), tmp: ti.template(), n):
        """a[k] <- a[perm[k]] for k < n, through tmp."""
        for k in range(n):
            tmp[k] = a[self.perm[k]]
        for k in range(n):
            a[k] = ti.cast(tmp[k], a.dtype)

    @ti.kernel
    def permute(self):
        """The permutation of reorder(). Any permutation is valid; this one is spatially local.

        Reads cell_list; writes perm, x, v, w, f, t, radius, mass, inv_mass, inv_inertia, pid,
        wall_dt, wall_mask (and f_ext, int_dt), rebuild. The slots are by pid and do not move.
        """
        n = self.n[None]
        for k in range(n):
            self.perm[k] = self.cell_list[k]
        for a in ti.static((self.x, self.v, self.w, self.f, self.t)):
            self._permute(a, self.tmp_v, n)
        for a in ti.static((self.radius, self.mass, self.inv_mass, self.inv_inertia)):
            self._permute(a, self.tmp_s, n)
        for a in ti.static((self.pid, self.wall_mask)):
            self._permute(a, self.tmp_i, n)
        for wl in ti.static(range(6)):
            for k in range(n):
                self.tmp_v[k] = self.wall_dt[self.perm[k], wl]
            for k in range(n):
                self.wall_dt[k, wl] = ti.cast(self.tmp_v[k], self.wall_dt.dtype)
        if ti.static(self.has_ext):
            self._permute(self.f_ext, self.tmp_v, n)
        if ti.static(self.has_body):
            self._permute(self.int_dt, self.tmp_v, n)
        self.rebuild[None] |= REBUILD_ASKED  # the lists hold memory indices
