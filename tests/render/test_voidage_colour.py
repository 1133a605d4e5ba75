"""Colour by the gas voidage at the bead: the offline interpolation (render.live.voidage_at, numpy)
equals what the drag law sees (coupling.exchange eps_p, the CIC gather of the cell voidage with
out-of-grid weights folded onto the boundary nodes, or wrapped on periodic axes) to round-off,
1e-12."""
import numpy as np
import pytest

from tests.support import GLASS, TABLE1, started_model
from dpib_taichi.render.live import colour_values, voidage_at
from dpib_taichi.scene import toml_text
from dpib_taichi.scene.load import load_scene


@pytest.mark.parametrize("periodic", [[], ["x", "y"]])
def test_offline_voidage_equals_the_exchange_gather(periodic):
    data = dict(name="eps", domain=dict(size=[0.006, 0.006, 0.008], periodic=periodic),
                particles=dict(**GLASS, count=400, seed=2), contact=TABLE1,
                fluid=dict(density=1.2, viscosity=1.8e-5, cells=[4, 4, 5]), time=dict(end=0.001))
    m = started_model(load_scene(text=toml_text.dumps(data), name="eps"))
    m.step()  # a flow step: eps from the beads, gathered back to them
    grid, exch = m.gas.grid, m.gas.exchange
    exch.interpolate()  # gathered at the beads' current positions (they moved in the DEM step)
    n = m.dem.n[None]
    x = m.dem.x.to_numpy()[:n]
    live = exch.eps_p.to_numpy()[:n]
    off = voidage_at(x, grid.eps.to_numpy(), data["domain"]["size"], periodic)
    if periodic:  # beads within half a cell of a seam: wrapped, not folded
        h = 0.006 / 4
        assert np.any(np.minimum(x[:, 0], 0.006 - x[:, 0]) < 0.5 * h)
    assert live.min() < 0.99  # the bed is resolved: not a trivial all-ones field
    np.testing.assert_allclose(off, live, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(colour_values("voidage", x, None, None, off), off)
