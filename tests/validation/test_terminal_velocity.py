"""One 0.5 mm glass bead falling from rest in still air reaches its terminal velocity.

Reference: 3.71 m/s (Re about 124) for 0.5 mm glass (2500 kg/m^3) in air (1.2 kg/m^3,
1.8e-5 Pa s) with the Wen-Yu drag at eps -> 1 (the issue; the law itself gives 3.706,
tests/unit/test_drag_laws.py). Tolerance 2%.
Set-up: a closed column one gas cell (3 mm = 6 d) wide and 5 m tall, free-slip gas walls, so
the air cannot circulate around the bead and stays still (it moves only to make room for the
bead's volume, ~3e-5 m/s); the bead falls 4.8 m in 1.6 s, by when the law's approach to
terminal velocity is within 0.5%. The bead touches nothing, so its contact law does not enter:
a soft spring (k_n = 1 N/m, bead-wall t_c = 1.3e-3 s) lets the DEM step be 1e-4 s (t_c/13),
still 3,900 times shorter than the bead's drag relaxation time (about 0.39 s at Re 124), so
16,000 steps instead of 160,000 (the flow step, 5e-4 s, is unchanged): v = 3.681696 m/s
against 3.681686 with k_n = 100 N/m and dt = 1e-5 s (3e-6 apart); max |w_gas| 8.9e-3 m/s (0.24%
of the bead's speed) in both.
"""
from tests.support import scene_from, started_model

H = 5.0


def test_single_bead_terminal_velocity():
    sc = scene_from(dict(size=[0.003, 0.003, H], walls=["x-", "x+", "y-", "y+", "z-", "z+"]),
                    dict(diameter=5e-4, density=2500.0, positions=[[0.0015, 0.0015, H - 0.002]]),
                    dict(k_n=1.0, e_n=0.97, e_t=0.33, friction=0.1),
                    dict(end=1.6, dem_dt=1e-4, flow_dt_max=5e-4, reorder_steps=0),
                    fluid=dict(density=1.2, viscosity=1.8e-5, cells=[1, 1, int(H / 0.003)],
                               side_walls="free-slip", tolerance=1e-8))
    m = started_model(sc)
    for _ in range(sc.derived["end_steps"]):
        m.step()
    v = m.dem.v.to_numpy()[0]
    z = m.dem.x.to_numpy()[0, 2]
    w = m.gas.grid.w.to_numpy()
    print(f"after {m.time:.3f} s: v = {v} m/s, fell {H - 0.002 - z:.3f} m, max |w_gas| = {abs(w).max():.2e} m/s")
    assert z > 0.05, "the bead reached the floor"
    assert abs(-v[2] / 3.71 - 1.0) < 0.02
