"""The Simulation: clock, schedules, guards, output and clean stops.

Schedules are counted in DEM steps: every interval of the scene (series,
snapshot, checkpoint) is rounded to a whole number of steps, and the times
written are exact multiples of dt. Guards run every ``GUARD_STEPS`` steps and
before every output: NaN/inf, overlap beyond the scene limit, a bead
outside the box (through an open face with ``domain.on_escape = "remove"``:
taken out of the run instead), contact-history overflow. A failing guard stops the run
with what, which bead, step and time, sets ``status = "failed: ..."`` and
keeps the last good checkpoint (a checkpoint is written only after the
guards pass). SIGINT or SIGTERM stops at the next guard point with a checkpoint and
``status = "interrupted"`` (``stop_signal`` says which).
"""
from __future__ import annotations

import signal
import sys
import time as _time

import numpy as np

from ..errors import OutputError, RunFailure
from ..physics.dem.guards import (BIG, F_ESCAPE, F_INTRUDER, F_NAN, F_NEIGHBOURS, F_OVERFLOW, F_OVERLAP,
                                  I_ESCAPE, I_NAN)

GUARD_STEPS = 100
# signals that stop a run at the next safe point with a checkpoint: Ctrl-C, and what batch
# systems (Slurm, PBS, Kubernetes, Dask) send to end a job
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Simulation:
    """Drives a Model to the scene's end time, writing through a RunWriter."""

    def __init__(self, model, writer=None, quiet: bool = False, progress: bool | None = None,
                 log=print, hooks=()):
        """hooks: scheduled readers (e.g. the live renderer). Each has ``every_steps`` (int),
        ``__call__(sim)`` run when the step count is a multiple of it (after the guards and
        the output of that step) and ``finish(sim)`` run once at the end (any status)."""
        self.model = model
        self.writer = writer
        self.hooks = list(hooks)
        d = model.scene.derived
        self.end_steps = d["end_steps"]
        self.series_steps = d["series_steps"]
        self.snapshot_steps = d["snapshot_steps"]
        self.checkpoint_steps = d["checkpoint_steps"]
        self.ckpt_wall = model.scene.data["output"]["checkpoint_wall_seconds"]
        self.quiet = quiet
        self.progress = (not quiet and sys.stderr.isatty()) if progress is None else progress
        self.log = (lambda *a, **k: None) if quiet else log
        self.interrupted = False
        self.stop_signal = signal.SIGINT  # the signal that set interrupted (SIGINT or SIGTERM)
        self.wall_seconds = 0.0
        self.compile_seconds = 0.0
        self.hook_seconds = 0.0  # scheduled readers (rendering): not stepping time
        self.prior_wall = 0.0
        self.last_flush_wall = _time.perf_counter()
        # (E at the start of the run, energy scale so far): in the checkpoint, so that a resumed
        # run's energy guard judges by the same reference as the uninterrupted run's
        self.energy_ref = None
        self.checked_step = None  # the step of the last guard check that passed
        # intruder.end_after_stop: the stopping time is watched on the /intruder rows
        body_keys = model.scene.data.get("intruder", {}) if getattr(model, "body", None) is not None else {}
        self.end_after_stop = body_keys.get("end_after_stop")
        self.last_row_vz = float("nan")  # the vertical velocity of the last /intruder row
        self.stop_time = float("nan")    # the stopping time once seen

    # ------------------------------------------------------------ output pieces
    def series_row(self, reset: bool = True) -> dict:
        """Global diagnostics; max_overlap is the largest since the last scheduled row."""
        dem = self.model.dem
        s = dem.read_sums()
        row = dict(time=self.model.time, step=self.model.step_index,
                   kinetic_energy=s["kinetic_energy"], kinetic_rotational=s["kinetic_rotational"],
                   potential_gravity=s["potential_gravity"], elastic_energy=s["elastic_energy"],
                   momentum=s["momentum"], max_speed=s["max_speed"],
                   max_overlap=s["max_overlap"], escaped=s["escaped"])
        if reset:
            dem.max_overlap[None] = 0.0
        if getattr(self.model, "gas", None) is not None:
            gas = self.model.gas
            grid, flow, exch = gas.grid, gas.flow, gas.exchange
            it, res = self.model.last_solve
            gas_momentum, wall_force = flow.budget()
            row.update(pressure_iterations=int(it), pressure_residual=float(res),
                       voidage_clamped=int(exch.clamped()),
                       pressure_drop=flow.pressure_drop(),
                       mean_voidage=float(grid.eps.to_numpy().mean()),
                       gas_momentum=gas_momentum, gas_wall_force=wall_force)
        return row

    def intruder_row(self) -> dict:
        """/intruder: the state and the contact and gas forces (and torques) on the intruder,
        kept apart (docs/runfile.md); force_fluid is the gas force of the last flow step."""
        st = self.model.body.state()
        row = dict(time=self.model.time, step=self.model.step_index)
        row.update(st)
        return row

    def _rows(self, reset: bool = True):
        self.writer.add_row("series", self.series_row(reset=reset))
        if getattr(self.model, "body", None) is not None:
            row = self.intruder_row()
            self.writer.add_row("intruder", row)
            if self.end_after_stop is not None and reset:  # scheduled rows only (as a resume keeps them)
                self._watch_stop(float(row["time"]), float(row["velocity"][2]))

    def _watch_stop(self, t: float, vz: float):
        """intruder.end_after_stop: at the first row whose v_z >= 0 after one with v_z < 0 (the
        stopping time of analysis.kinematics, there interpolated between the two rows), bring
        the end forward to this row's time plus end_after_stop (never past time.end)."""
        if self.stop_time != self.stop_time and self.last_row_vz < 0.0 <= vz:
            self.stop_time = t
            self._end_at_stop()
            self.log(f"the intruder stopped by t = {t:.6g} s; the run ends at t = "
                     f"{self.end_steps * self.model.dt:.6g} s (intruder.end_after_stop)")
        self.last_row_vz = vz

    def _end_at_stop(self):
        after = int(np.ceil(self.end_after_stop / self.model.dt - 1e-9))
        self.end_steps = min(self.end_steps, int(round(self.stop_time / self.model.dt)) + after)

    def restore(self, ck: dict):
        """What the Simulation keeps in a checkpoint (:meth:`checkpoint`), on resume: the energy
        guard's reference and the stop watch (a checkpoint of an earlier version may lack them:
        the guard then takes its reference at the resume, the watch starts unseen)."""
        ref = ck.get("energy_ref")
        if ref is not None and np.all(np.isfinite(ref)):
            self.energy_ref = [float(ref[0]), float(ref[1])]
        if self.end_after_stop is not None and "stop_watch" in ck:
            self.last_row_vz, self.stop_time = (float(v) for v in ck["stop_watch"])
            if self.stop_time == self.stop_time:
                self._end_at_stop()

    def snapshot(self) -> dict:
        snap = {"particles": self.model.dem.arrays(by_pid=True)}
        body = getattr(self.model, "body", None)
        if body is not None:
            st = body.state()
            snap["intruder"] = dict(position=st["position"], velocity=st["velocity"],
                                    angular_velocity=st["angular_velocity"], radius=np.float64(body.radius))
        if getattr(self.model, "gas", None) is not None:
            grid, flow = self.model.gas.grid, self.model.gas.flow
            snap["fluid"] = dict(voidage=grid.eps.to_numpy(), pressure=grid.p.to_numpy(),
                                 velocity=flow.velocity_at_cell_centres())
        return snap

    def checkpoint(self) -> dict:
        st = self.model.state()
        st["time"] = np.float64(self.model.time)
        if self.end_after_stop is not None:
            st["stop_watch"] = np.array([self.last_row_vz, self.stop_time], dtype=np.float64)
        st["energy_ref"] = np.array(self.energy_ref if self.energy_ref is not None else [np.nan, np.nan],
                                    dtype=np.float64)
        return st

    # ------------------------------------------------------------ guards
    def guard(self):
        dem = self.model.dem
        dem.check_state()
        flags = dem.read_flags()
        remove = self.model.scene.data["domain"]["on_escape"] == "remove"
        if flags[F_ESCAPE] != BIG and remove:  # ejecta over an open face leave the run; through a wall is a failure
            before = int(dem.n_escaped[None])
            dem.park_escaped()
            left = int(dem.n_escaped[None]) - before
            if left:
                self.log(f"note: {left} bead(s) left through an open face by t = {self.model.time:.6g} s "
                         f"({before + left} in all); taken out of the run (series: escaped)")
                dem.flags[F_ESCAPE] = BIG
                dem.check_state()
                flags = dem.read_flags()
        if np.all(flags == BIG):
            body = getattr(self.model, "body", None)
            st = body.state() if body is not None else None  # one read, for both guards
            if getattr(self.model, "ib", None) is not None:
                self._intruder_cfl(st)
            self._energy_guard(st)
            self._clamp_guard()
            self.checked_step = self.model.step_index
            return
        step, t = self.model.step_index, self.model.time
        arr = dem.arrays(by_pid=True)

        def where(pid):
            return (f"bead {pid} at x = {np.array2string(arr['position'][pid], precision=5)} m, "
                    f"v = {np.array2string(arr['velocity'][pid], precision=4)} m/s")

        if flags[F_NAN] != BIG:
            what = f"NaN or inf in the bead state: {where(flags[F_NAN])}"
        elif flags[F_NEIGHBOURS] == -1:
            what = (f"neighbour-list overflow: more than {dem.pair_capacity} listed pairs "
                    f"({dem.pair_capacity // dem.capacity} per bead of capacity; a strongly compressed or very "
                    f"polydisperse bed)")
        elif flags[F_NEIGHBOURS] != BIG:
            what = (f"neighbour-list overflow: {where(flags[F_NEIGHBOURS])} has more than "
                    f"{dem.max_neighbours} beads within reach (a strongly compressed or very polydisperse bed)")
        elif flags[F_OVERFLOW] != BIG:
            what = (f"contact-history overflow: {where(flags[F_OVERFLOW])} has more than "
                    f"{dem.slots} contacts (raise contact.slots, at most 31)")
        elif flags[F_OVERLAP] != BIG:
            what = (f"overlap beyond contact.max_overlap = {self.model.scene.data['contact']['max_overlap']:g} "
                    f"of the smaller diameter (largest {float(dem.max_overlap[None]):.3g}): "
                    f"{where(flags[F_OVERLAP])}; " + ("the step is too large for the impact speeds or k_n too small"
                                                  if step > 0 else "in the initial state: the beads given overlap"))
        elif flags[F_INTRUDER] != BIG:
            st = self.model.body.state()
            at = (f"intruder at X = {np.array2string(st['position'], precision=5)} m, "
                  f"V = {np.array2string(st['velocity'], precision=4)} m/s")
            if flags[F_INTRUDER] == I_NAN:
                what = f"NaN or inf in the intruder state: {at}"
            elif flags[F_INTRUDER] == I_ESCAPE:
                what = f"the intruder left the domain: {at}, box {list(dem.box[None])}"
            else:
                what = (f"intruder-wall overlap beyond contact.max_overlap = "
                        f"{self.model.scene.data['contact']['max_overlap']:g} of its diameter: {at}")
        else:
            pid = int(flags[F_ESCAPE])
            what = f"bead left the domain: {where(pid)} is outside the box {list(dem.box[None])}"
            faces = self._faces_crossed(arr["position"][pid], [float(b) for b in dem.box[None]])
            walls = self.model.scene.data["domain"]["walls"]
            open_ = [f for f in faces if f not in walls]
            if open_ and not remove:
                what += (f", through the open face {open_[0]} (domain.on_escape = \"remove\" takes such "
                         f"beads out of the run instead)")
            elif faces:
                what += f", through the wall {faces[0]} (a bead passed through a wall: the step is too large)"
        # the guards run every GUARD_STEPS steps and at each output: say since when it can be
        since = "" if self.checked_step is None else f" (the check before, at step {self.checked_step}, passed)"
        raise RunFailure(f"{what}; at step {step}, t = {t:.6g} s{since}")

    @staticmethod
    def _faces_crossed(x, box) -> list[str]:
        """The box faces (x-, x+, ...) beyond which the point x lies."""
        out = []
        for a, axis in enumerate("xyz"):
            if x[a] < 0.0:
                out.append(axis + "-")
            elif x[a] > box[a]:
                out.append(axis + "+")
        return out

    def _energy_source(self) -> bool:
        """True when something may feed mechanical energy in: a gas inflow, a prescribed intruder."""
        sc = self.model.scene.data
        if "fluid" in sc:
            ramp = sc["fluid"]["inflow_velocity"]
            if (ramp != 0.0) if isinstance(ramp, float) else any(u != 0.0 for _, u in ramp):
                return True
        return "intruder" in sc and sc["intruder"]["mode"] == "prescribed"

    def mechanical_energy(self, st: dict | None = None) -> tuple[float, float]:
        """(E, KE): beads' kinetic + gravitational + elastic energy, plus the intruder's kinetic
        and gravitational energy, J (st: the intruder's state() when the caller has read it)."""
        s = self.model.dem.read_sums()
        e = s["kinetic_energy"] + s["potential_gravity"] + s["elastic_energy"]
        ke = s["kinetic_energy"]
        body = getattr(self.model, "body", None)
        if body is not None:
            st = st if st is not None else body.state()
            k = 0.5 * body.mass * float(st["velocity"] @ st["velocity"]) + \
                0.5 * body.inertia * float(st["angular_velocity"] @ st["angular_velocity"])
            e += k - body.mass * float(np.dot(body.gravity, st["position"]))
            ke += k
        return e, ke

    def _energy_guard(self, st: dict | None = None):
        """Without a source the total mechanical energy can only fall (dashpots, friction, drag);
        a rise beyond time.max_energy_rise of the energy scale (the largest kinetic energy so far
        plus the work of lifting every bead by its diameter and the intruder by its own) means
        the integration is unstable."""
        if self._energy_source():
            return
        e, ke = self.mechanical_energy(st)
        d = self.model.scene.derived
        g = float(np.linalg.norm(self.model.scene.data["domain"]["gravity"]))
        lift = d["n_beads"] * d["m_mean"] * g * d["d_mean"]
        body = getattr(self.model, "body", None)
        if body is not None:
            lift += body.mass * g * body.diameter
        if self.energy_ref is None:
            self.energy_ref = [e, ke + lift]
            return
        self.energy_ref[1] = max(self.energy_ref[1], ke + lift)
        e0, scale = self.energy_ref
        limit = self.model.scene.data["time"]["max_energy_rise"]
        if scale > 0.0 and e - e0 > limit * scale:
            raise RunFailure(f"the total mechanical energy rose by {e - e0:.4g} J ({(e - e0) / scale:.3g} of the "
                             f"energy scale {scale:.4g} J, limit time.max_energy_rise = {limit:g}) with no source "
                             f"(no inflow, no prescribed intruder): the integration is unstable (dt = {d['dt']:.4g} s "
                             f"= t_c,min/{d['steps_per_collision']:.3g}); at step {self.model.step_index}, "
                             f"t = {self.model.time:.6g} s")

    def _clamp_guard(self):
        """More than fluid.max_clamped_fraction of the cells at eps_min: the beads are packed
        beyond what the drag closures and the continuity equation can represent."""
        gas = getattr(self.model, "gas", None)
        if gas is None:
            return
        grid, exch = gas.grid, gas.exchange
        n = exch.clamped()
        total = int(np.prod(grid.shape))
        f = self.model.scene.data["fluid"]
        if n > f["max_clamped_fraction"] * total:
            raise RunFailure(f"{n} of {total} gas cells have the voidage clamped at fluid.eps_min = {f['eps_min']:g} "
                             f"(limit fluid.max_clamped_fraction = {f['max_clamped_fraction']:g}): the beads are packed "
                             "denser than the model allows (overlaps too large: a softer k_n or a too large step); "
                             f"at step {self.model.step_index}, t = {self.model.time:.6g} s")

    def _intruder_cfl(self, st: dict):
        """The flow step was chosen for a bound on the intruder's speed (scene/numerics.py); stop if
        the intruder moves more than half a cell in one flow step (the IB forcing lags it)."""
        d = self.model.scene.derived
        v = float(np.linalg.norm(st["velocity"]))
        if v * d["flow_dt"] > d["flow_cfl_intruder"]:
            raise RunFailure(f"the intruder moves {v:.4g} m/s, more than half a gas cell "
                             f"({2 * d['flow_cfl_intruder']:.4g} m) per flow step dt_f = {d['flow_dt']:.4g} s "
                             f"(the flow step assumed at most {d['flow_u_intruder']:.4g} m/s); set time.flow_dt_max "
                             f"below {d['flow_cfl_intruder'] / max(v, 1e-300):.3g} s; at step {self.model.step_index}, "
                             f"t = {self.model.time:.6g} s")

    # ------------------------------------------------------------ loop
    def _next_event(self, s: int) -> int:
        cands = [self.end_steps]
        for every in (self.series_steps, self.snapshot_steps, self.checkpoint_steps, GUARD_STEPS,
                      *(h.every_steps for h in self.hooks)):
            cands.append((s // every + 1) * every)
        return min(c for c in cands if c > s)

    def _status_attrs(self, status: str) -> dict:
        attrs = dict(status=status, steps=self.model.step_index, sim_time=self.model.time,
                     wall_seconds=self.prior_wall + self.wall_seconds,
                     compile_seconds=self.compile_seconds, hook_seconds=self.hook_seconds)
        if self.stop_time == self.stop_time:
            attrs["intruder_stop_time"] = self.stop_time
        return attrs

    def flush(self, status: str = "running", with_checkpoint: bool = True):
        if self.writer is None:
            return
        self.writer.flush(self.checkpoint() if with_checkpoint else None, self._status_attrs(status))
        self.last_flush_wall = _time.perf_counter()

    def _record_failure(self, exc: RunFailure):
        """Write the failure into the run file (rows up to it; the checkpoint left as it was).
        When writing is what failed (OutputError) this is tried once and may fail too: the run
        file then stays as its last complete flush left it (status "running", resumable)."""
        if self.writer is None:
            return
        try:
            self.writer.flush(None, self._status_attrs(f"failed: {exc}"))
        except OutputError:
            if not isinstance(exc, OutputError):
                raise

    def _hook(self, h):
        """One scheduled reader (e.g. a frame of the live renderer); a write error is OutputError."""
        try:
            h(self)
        except OSError as exc:
            raise OutputError(f"{(exc.strerror or str(exc)).lower()} writing "
                              f"{exc.filename or 'the output'} at t = {self.model.time:.6g} s") from None

    def run(self, fresh: bool = True) -> str:
        """Run to the end; returns the final status. Raises RunFailure after recording it."""
        def on_signal(signum, frame):
            self.interrupted = True
            self.stop_signal = signum

        old = {}
        try:
            for sig in STOP_SIGNALS:
                old[sig] = signal.getsignal(sig)
                signal.signal(sig, on_signal)
        except ValueError:  # not the main thread
            old = {}
        try:
            return self._run(fresh)
        finally:
            for h in self.hooks:
                h.finish(self)
            for sig, handler in old.items():
                signal.signal(sig, handler)

    def _run(self, fresh: bool) -> str:
        m = self.model
        if fresh and self.writer is not None:
            try:
                self.guard()
            except RunFailure as exc:  # the initial state: the file records it (there is no checkpoint)
                self.writer.add_snapshot(0, m.time, self.snapshot())
                self._record_failure(exc)
                raise
            self._rows()
            self.writer.add_snapshot(0, m.time, self.snapshot())
            self.flush()
        if fresh:
            for h in self.hooks:
                self._hook(h)
        t_start = _time.perf_counter()
        first = True
        bar = _ProgressBar(m.step_index, self.end_steps) if self.progress else None
        try:
            while m.step_index < self.end_steps:
                target = self._next_event(m.step_index)
                t0 = _time.perf_counter()
                if first:
                    m.step()
                    m.dem.n[None]  # sync: the first step includes compilation
                    self.compile_seconds = _time.perf_counter() - t0
                    first = False
                m.advance(target - m.step_index)
                s = m.step_index
                self.guard()
                self.wall_seconds = _time.perf_counter() - t_start - self.compile_seconds - self.hook_seconds
                if self.writer is not None:
                    if s % self.series_steps == 0 or s == self.end_steps:
                        # an off-schedule last row leaves the running maximum for a resume
                        self._rows(reset=s % self.series_steps == 0)
                    if s % self.snapshot_steps == 0 or s == self.end_steps:
                        self.writer.add_snapshot(s, m.time, self.snapshot())
                    due = s % self.checkpoint_steps == 0 or s == self.end_steps or \
                        _time.perf_counter() - self.last_flush_wall > self.ckpt_wall
                    if due and s < self.end_steps:
                        self.flush()
                for h in self.hooks:
                    if s % h.every_steps == 0 or s == self.end_steps:
                        t_h = _time.perf_counter()
                        self._hook(h)
                        self.hook_seconds += _time.perf_counter() - t_h
                if self.interrupted:
                    self.log(f"\ninterrupted ({signal.Signals(self.stop_signal).name}) at step {s}, "
                             f"t = {m.time:.6g} s; checkpoint written")
                    self.flush("interrupted")
                    return "interrupted"
                if bar is not None:
                    bar.update(s, m.time)
        except RunFailure as exc:
            self.wall_seconds = _time.perf_counter() - t_start - self.compile_seconds - self.hook_seconds
            self._record_failure(exc)
            raise
        finally:
            if bar is not None:
                bar.close()
        self.wall_seconds = _time.perf_counter() - t_start - self.compile_seconds - self.hook_seconds
        self.flush("finished")
        return "finished"


class _ProgressBar:
    """A terminal progress bar on stderr (rich): simulated time, steps done of all, steps per
    second, time left."""

    def __init__(self, start: int, end: int):
        from rich.console import Console
        from rich.progress import (BarColumn, MofNCompleteColumn, Progress, ProgressColumn, TextColumn,
                                   TimeRemainingColumn)
        from rich.text import Text

        class Rate(ProgressColumn):
            def render(self, task):
                return Text("" if task.speed is None else f"{task.speed:.0f} steps/s")

        self._progress = Progress(TextColumn("t = {task.fields[t]} s"), BarColumn(), MofNCompleteColumn(),
                                  TextColumn("steps"), Rate(), TimeRemainingColumn(),
                                  console=Console(stderr=True), transient=False)
        self._task = self._progress.add_task("run", total=end, completed=start, t="0")
        self._progress.start()

    def update(self, step: int, time: float):
        self._progress.update(self._task, completed=step, t=f"{time:.5g}")

    def close(self):
        self._progress.stop()
