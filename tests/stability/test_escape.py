"""A bead leaving through a face that is not a wall: by default the run stops with a failure
naming the bead, the face, the step and the time; with
domain.on_escape = "remove" such ejecta leave the run and it goes on (impacts throw beads out).

Reference: a bead thrown straight up at v0 from z0 in gravity passes the open top of a box of
height L when v0^2 > 2 g (L - z0): here v0 = 1 m/s from 2 mm in a 20 mm box (reaches 53 mm), so
it leaves at t = (v0 - sqrt(v0^2 - 2 g (L - z0)))/g = 21.6 ms; the run then finishes with the
bead counted in /series/escaped, taken out (mass and radius 0: no energy, contacts, drag), and
the other bead untouched (still at rest on the floor, its energy unchanged to round-off).
"""
import math
import re

import numpy as np
import pytest

from tests.support import GLASS, TABLE1, started_model
from dpib_taichi.errors import RunFailure
from dpib_taichi.scene import toml_text
from dpib_taichi.scene.load import load_scene
from dpib_taichi.simulation import Simulation


def test_bead_over_the_open_top_is_taken_out_and_the_run_goes_on():
    r = 0.5 * GLASS["diameter"]
    data = dict(name="escape", domain=dict(size=[0.004, 0.004, 0.02], on_escape="remove"),
                particles=dict(**GLASS, positions=[[0.001, 0.002, 0.002], [0.003, 0.002, r]],
                               velocities=[[0.0, 0.0, 1.0], [0.0, 0.0, 0.0]]),
                contact=TABLE1, time=dict(end=0.04), output=dict(series_interval=0.001))
    sc = load_scene(text=toml_text.dumps(data), name="escape")
    m = started_model(sc)
    rows = []

    class W:  # a writer that keeps the series rows in memory
        def add_row(self, group, row):
            if group == "series":
                rows.append(row)

        def add_snapshot(self, *a):
            pass

        def flush(self, *a):
            pass

    sim = Simulation(m, writer=W(), quiet=True)
    assert sim.run() == "finished"
    esc = np.array([row["escaped"] for row in rows])
    t = np.array([row["time"] for row in rows])
    g, v0, z0, L = 9.81, 1.0, 0.002, 0.02
    t_out = (v0 - math.sqrt(v0 ** 2 - 2 * g * (L - z0))) / g
    assert esc[-1] == 1
    first = t[np.argmax(esc > 0)]  # seen at the first guard (every 100 steps) after leaving
    assert t_out <= first <= t_out + 100 * sc.derived["dt"] + 1e-3
    a = m.dem.arrays()
    assert a["radius"][0] == 0.0 and a["position"][0][2] > L
    assert a["radius"][1] == r and abs(a["position"][1][2] - r) < 1e-3 * r
    assert np.allclose(a["velocity"][1], 0.0, atol=1e-6)


def test_bead_out_through_a_side_face_under_a_lid_is_parked_without_harm():
    """A closed lid (z+ wall) and an open x+ face: a bead shot sideways leaves through x+ at
    t = 1 mm / (1 m/s) = 1 ms and is parked above the top, behind the lid. A parked bead has no
    mass and no radius: it must take part in no wall or bead contact (the wall dashpot of a
    massless bead is infinite: NaN before the fix), and the run finishes."""
    r = 0.5 * GLASS["diameter"]
    data = dict(name="side_escape", domain=dict(size=[0.004, 0.004, 0.004], walls=["x-", "y-", "y+", "z-", "z+"],
                                                       on_escape="remove"),
                particles=dict(**GLASS, positions=[[0.003, 0.002, 0.002], [0.001, 0.002, r]],
                               velocities=[[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]]),
                contact=TABLE1, time=dict(end=0.01), output=dict(series_interval=0.001))
    sc = load_scene(text=toml_text.dumps(data), name="side_escape")
    m = started_model(sc)
    sim = Simulation(m, writer=None, quiet=True)
    assert sim.run() == "finished"
    a = m.dem.arrays()
    assert int(m.dem.n_escaped[None]) == 1
    assert a["radius"][0] == 0.0 and a["position"][0][2] > 0.004  # parked behind the lid
    assert np.all(np.isfinite(a["velocity"])) and np.allclose(a["velocity"][0], 0.0)
    assert a["radius"][1] == r and abs(a["position"][1][2] - r) < 1e-3 * r


def test_bead_over_the_open_top_stops_the_run_by_default():
    """The first scene without domain.on_escape: the bead thrown up leaves through the open top
    (z+) at t = 21.6 ms (above); the guard after it (every 100 steps) stops the run with a
    failure that names bead 0, the face z+, the step and the time, and the writer is told
    status = "failed: ..." with no new checkpoint (the last good one stays in the file)."""
    r = 0.5 * GLASS["diameter"]
    data = dict(name="escape_stop", domain=dict(size=[0.004, 0.004, 0.02]),
                particles=dict(**GLASS, positions=[[0.001, 0.002, 0.002], [0.003, 0.002, r]],
                               velocities=[[0.0, 0.0, 1.0], [0.0, 0.0, 0.0]]),
                contact=TABLE1, time=dict(end=0.04), output=dict(series_interval=0.001))
    sc = load_scene(text=toml_text.dumps(data), name="escape_stop")
    assert sc.data["domain"]["on_escape"] == "stop"
    m = started_model(sc)
    flushes = []

    class W:
        def add_row(self, group, row):
            pass

        def add_snapshot(self, *a):
            pass

        def flush(self, checkpoint, attrs):
            flushes.append((checkpoint is not None, attrs["status"]))

    sim = Simulation(m, writer=W(), quiet=True)
    with pytest.raises(RunFailure) as caught:
        sim.run()
    msg = str(caught.value)
    g, v0, z0, L = 9.81, 1.0, 0.002, 0.02
    t_out = (v0 - math.sqrt(v0 ** 2 - 2 * g * (L - z0))) / g
    assert "bead 0 " in msg and "open face z+" in msg and "on_escape" in msg, msg
    assert t_out <= m.time <= t_out + 100 * sc.derived["dt"] + 1e-3  # stopped at the first guard after
    assert f"at step {m.step_index}," in msg
    before = int(re.search(r"\(the check before, at step (\d+), passed\)", msg).group(1))
    assert m.step_index - 100 <= before < m.step_index  # guards every 100 steps and at each output
    assert flushes[-1][0] is False and flushes[-1][1].startswith("failed: bead left the domain")
    assert int(m.dem.n_escaped[None]) == 0


def test_parallel_park_equals_the_serial_pass():
    """park_escaped lists the leaving beads in parallel and parks them in memory order, one
    thread each. Reference: the serial pass in memory order (_park_serial); tolerance zero (the
    same sites and the same writes, bit for bit). 40 of 300 beads lifted over the open top, at
    scattered memory positions, and 3 pushed through the floor (a wall: they stay, for the
    escape guard)."""
    from tests.support import small_bed
    data = small_bed("park", [0.006, 0.006, 0.012], 300, 0.001, seed=3, domain=dict(on_escape="remove"))
    m = started_model(load_scene(text=toml_text.dumps(data), name="park"))
    dem = m.dem
    n, top = dem.n[None], float(dem.box[None][2])
    rng = np.random.default_rng(7)
    x = dem.x.to_numpy()
    moved = rng.choice(n, 43, replace=False)
    x[moved[:40], 2] = top + 1e-3 + 2e-3 * rng.random(40)
    x[moved[40:], 2] = -1e-4
    dem.x.from_numpy(x)
    start = dem.state()
    dem._park_serial()
    ref = dem.state()
    dem.set_state(start)
    dem.park_escaped()
    got = dem.state()
    assert int(ref["n_escaped"]) == 40 and int(dem.n_leaving[None]) == 40
    for k in ref:
        assert np.array_equal(ref[k], got[k]), k
    assert np.all(got["radius"][moved[:40]] == 0.0) and np.all(got["radius"][moved[40:]] > 0.0)
