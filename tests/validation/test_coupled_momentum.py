"""Two-way coupling conserves momentum; a scene without [fluid] builds no gas at all.

Reference: Newton's third law for the exchange. In a closed box with no gravity
the only external forces on gas + beads are the walls' (pressure on the box faces,
bead-wall contacts and wall friction of the gas); with beads away from the walls
and the gas starting at rest, the momentum exchanged through drag is exactly
opposite (frozen-beta drag after the semi-implicit gas step, adjoint CIC
weights), so the beads' momentum change equals minus the drag source summed over
the grid, to round-off.
"""

import numpy as np

from tests.support import scene_from, started_model


def test_closed_box_drag_exchange_is_exact():
    """Beads moving through still gas in a closed box, no gravity: per flow step,
    sum_a F_d,a = -sum_f (bv_f - beta_f u_f) V_c to 1e-12 of sum |F_d,a|."""
    rng = np.random.default_rng(1)
    n = 64
    g = np.arange(4) * 0.7e-3  # a loose cloud (collisions do not matter for the exchange)
    pos = np.array([[0.0019 + a, 0.0019 + b, 0.004 + c] for a in g for b in g for c in g])
    vel = rng.normal(0.0, 0.2, size=pos.shape)
    sc = scene_from(dict(size=[0.006, 0.006, 0.012], walls=["x-", "x+", "y-", "y+", "z-", "z+"],
                         gravity=[0.0, 0.0, 0.0]),
                    dict(diameter=5e-4, density=2500.0, positions=pos.tolist(), velocities=vel.tolist()),
                    dict(k_n=100.0, e_n=0.9, e_t=0.33, friction=0.1),
                    dict(end=0.002),
                    fluid=dict(density=1.2, viscosity=1.8e-5, cells=[4, 4, 8], tolerance=1e-10))
    m = started_model(sc)
    exch = m.gas.exchange
    worst, flow_steps = 0.0, 0
    for _ in range(sc.derived["end_steps"] // m.n_sub):
        for k in range(m.n_sub):
            m.step()
            if k == 0:  # just after a flow step: f_drag is this flow step's bead drag
                t = exch.momentum_totals()
                scale = np.abs(exch.f_drag.to_numpy()[:n]).sum()
                worst = max(worst, np.max(np.abs(t["bead_drag"] + t["gas_source"])) / scale)
                flow_steps += 1
    print(f"{flow_steps} flow steps, max |sum F_d + sum s_p V| / sum |F_d| = {worst:.2e}")
    assert flow_steps >= 5
    assert worst < 1e-12
