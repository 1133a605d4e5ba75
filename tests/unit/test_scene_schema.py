"""Scene schema, loader and derived numerics.

Fast: no Taichi kernel is built. Derived numbers are checked against values
worked out by hand here from the formulas of the linear spring-dashpot
(Cundall & Strack 1979; parameter choice of Deen et al. 2007, as written in
``dpib_taichi/scene/derived.py``) and against Table 1 of Xu et al. (2013).
"""
from __future__ import annotations

import copy
import glob
import math
import os

import pytest

from dpib_taichi import cli
from dpib_taichi.errors import SceneError
from dpib_taichi.scene import toml_text
from dpib_taichi.scene.load import (MIN_STEPS_PER_COLLISION, derived_attrs, describe, load_scene,
                                    parse_override)

from tests.support import PAIR, ROOT, edited_text  # noqa: E402

# every shipped scene (sweep files, which name a scene with a top-level `scene` key, excepted)
SCENES = sorted(p for p in glob.glob(os.path.join(ROOT, "scenes", "**", "*.toml"), recursive=True)
                if not any(line.startswith("scene =") for line in open(p)))

# Two 0.5 mm glass beads with the contact parameters of Table 1 of Xu et al. (2013).
D, RHO = 5e-4, 2500.0
K_N, E_N, E_T, MU = 100.0, 0.97, 0.33, 0.1
BASE = PAIR


def scene_text(**edits) -> str:
    """BASE with edits {"section.key": value} (None deletes the key), as TOML text."""
    return edited_text(BASE, edits.items())


def load(**edits):
    return load_scene(text=scene_text(**edits), name="pair")


def problems_of(text: str, overrides=()) -> list[str]:
    with pytest.raises(SceneError) as info:
        load_scene(text=text, overrides=overrides)
    return info.value.problems


# ---- hand formulas (independent of derived.py) --------------------------------------------

def hand_mass(d, rho):
    """m = rho pi d^3 / 6, kg."""
    return rho * math.pi * d ** 3 / 6.0


def hand_zeta(e):
    """Damping ratio c = -ln e / sqrt(pi^2 + ln^2 e)."""
    return -math.log(e) / math.sqrt(math.pi ** 2 + math.log(e) ** 2)


def hand_k_t(k_n, e_n, e_t):
    """k_t = (2/7) k_n (pi^2 + ln^2 e_t) / (pi^2 + ln^2 e_n), N/m."""
    return 2.0 / 7.0 * k_n * (math.pi ** 2 + math.log(e_t) ** 2) / (math.pi ** 2 + math.log(e_n) ** 2)


def hand_eta_n(k_n, e_n, m_eff):
    """eta_n = 2 c_n sqrt(m_eff k_n), kg/s."""
    return 2.0 * hand_zeta(e_n) * math.sqrt(m_eff * k_n)


def hand_eta_t(k_t, e_t, m_eff):
    """eta_t = 2 c_t sqrt((2/7) m_eff k_t), kg/s."""
    return 2.0 * hand_zeta(e_t) * math.sqrt(2.0 / 7.0 * m_eff * k_t)


def hand_t_c(k_n, e_n, m_eff):
    """t_c = pi / sqrt(k_n/m_eff - (eta_n / (2 m_eff))^2), s."""
    eta = hand_eta_n(k_n, e_n, m_eff)
    return math.pi / math.sqrt(k_n / m_eff - (eta / (2.0 * m_eff)) ** 2)


def sig(x, n):
    """x rounded to n significant figures."""
    return float(f"{x:.{n}g}")


# ---- derived quantities against hand values -------------------------------------------------

def test_k_t_from_e_t_matches_xu_table_1():
    """k_n = 100 N/m, e_n = 0.97, e_t = 0.33 give k_t = 32.13 N/m to 4 s.f.

    Reference: Table 1 of Xu, Padding, van der Hoef & Kuipers (2013);
    k_t = (2/7) k_n (pi^2 + ln^2 e_t) / (pi^2 + ln^2 e_n).
    """
    s = load()
    assert sig(s.law_pp.k_t, 4) == 32.13
    assert sig(hand_k_t(K_N, E_N, E_T), 4) == 32.13
    assert s.law_pp.k_t == pytest.approx(hand_k_t(K_N, E_N, E_T), rel=1e-12)
    assert s.law_pw.k_t == pytest.approx(s.law_pp.k_t, rel=1e-12)  # walls default to the bead values


def test_collision_time_two_glass_beads():
    """t_c = 8.99e-5 s (3 s.f.) for two 0.5 mm glass beads (2500 kg/m^3), Table 1 contact.

    Reference: derived.py docstring; t_c = pi / sqrt(k_n/m_eff - (eta_n/(2 m_eff))^2)
    with m_eff = m/2 for two equal beads and m_eff = m against a wall.
    """
    s = load()
    m = hand_mass(D, RHO)
    assert s.derived["m_mean"] == pytest.approx(m, rel=1e-12)
    assert sig(s.derived["t_c_pp"], 3) == 8.99e-5
    assert s.derived["t_c_pp"] == pytest.approx(hand_t_c(K_N, E_N, m / 2), rel=1e-12)
    assert s.derived["t_c_pw"] == pytest.approx(hand_t_c(K_N, E_N, m), rel=1e-12)
    # bead-wall: m_eff twice as large, so t_c longer by sqrt(2)
    assert s.derived["t_c_pw"] / s.derived["t_c_pp"] == pytest.approx(math.sqrt(2.0), rel=1e-12)


def test_damping_coefficients_by_hand():
    """eta_n = 2 c_n sqrt(m_eff k_n), eta_t = 2 c_t sqrt((2/7) m_eff k_t), c = -ln e / sqrt(pi^2 + ln^2 e).

    Reference: derived.py (Deen et al. 2007 parameter choice); bead-bead pairs
    use m_eff = m/2 (mean beads), bead-wall pairs m_eff = m.
    """
    s = load()
    m = hand_mass(D, RHO)
    k_t = hand_k_t(K_N, E_N, E_T)
    dd = s.derived
    assert dd["eta_n_pp"] == pytest.approx(hand_eta_n(K_N, E_N, m / 2), rel=1e-12)
    assert dd["eta_t_pp"] == pytest.approx(hand_eta_t(k_t, E_T, m / 2), rel=1e-12)
    assert dd["eta_n_pw"] == pytest.approx(hand_eta_n(K_N, E_N, m), rel=1e-12)
    assert dd["eta_t_pw"] == pytest.approx(hand_eta_t(k_t, E_T, m), rel=1e-12)
    # the numbers themselves (worked out once by hand, 3 s.f.)
    assert sig(dd["eta_n_pp"], 3) == 5.55e-5
    assert sig(dd["eta_t_pp"], 3) == 5.77e-4
    assert s.law_pp.c_n == pytest.approx(hand_zeta(E_N), rel=1e-12)
    assert s.law_pp.c_t == pytest.approx(hand_zeta(E_T), rel=1e-12)


def test_dt_is_t_c_min_over_20_by_default():
    """dt = t_c,min / 20 when time.dem_steps_per_collision is absent (the schema's default, 20).

    t_c,min is the shorter of the bead-bead and bead-wall collision times.
    """
    s = load()
    dd = s.derived
    assert s.data["time"]["dem_steps_per_collision"] == 20
    assert dd["t_c_min"] == pytest.approx(min(dd["t_c_pp"], dd["t_c_pw"]), rel=1e-15)
    assert dd["t_c_min"] == pytest.approx(dd["t_c_pp"], rel=1e-15)
    assert dd["dt"] == pytest.approx(dd["t_c_min"] / 20.0, rel=1e-12)
    assert dd["steps_per_collision"] == pytest.approx(20.0)
    assert dd["end_steps"] == math.ceil(0.005 / dd["dt"] - 1e-9)


def test_dt_uses_the_smallest_bead_of_a_size_distribution():
    """With diameter_std, t_c,min is the pair of two smallest beads, d_min = d - 3 std (truncated Gaussian).

    dt = t_c(m_eff = m(d_min)/2) / n with n = time.dem_steps_per_collision.
    """
    std = 2e-5
    s = load_scene(text=scene_text(**{"particles.positions": None, "particles.velocities": None,
                                      "particles.count": 20, "particles.diameter_std": std,
                                      "time.dem_steps_per_collision": 30}), place=False)
    m_min = hand_mass(D - 3 * std, RHO)
    assert s.derived["d_min"] == pytest.approx(D - 3 * std)
    assert s.derived["dt"] == pytest.approx(hand_t_c(K_N, E_N, m_min / 2) / 30.0, rel=1e-12)
    assert s.derived["n_beads"] == 20


def test_dem_steps_per_collision_sets_dt_and_8_is_accepted():
    """dt = t_c / n for n from the scene; n = 8 (the minimum) is accepted, n < 8 refused with the reason."""
    s = load(**{"time.dem_steps_per_collision": MIN_STEPS_PER_COLLISION})
    assert s.derived["dt"] == pytest.approx(s.derived["t_c_min"] / 8.0, rel=1e-12)
    (msg,) = problems_of(scene_text(**{"time.dem_steps_per_collision": 7}))
    assert msg.startswith("time.dem_steps_per_collision = 7: must be >= 8")
    assert "mis-integrate" in msg


def test_explicit_dem_dt_is_used():
    """time.dem_dt, when given and <= t_c,min/8, is the step itself."""
    s = load(**{"time.dem_dt": 1e-6})
    assert s.derived["dt"] == 1e-6


def test_explicit_k_t_is_honoured():
    """contact.k_t given: used as is for beads and (by default) walls, not derived from e_t."""
    s = load(**{"contact.k_t": 50.0})
    assert s.law_pp.k_t == 50.0
    assert s.law_pw.k_t == 50.0
    m = hand_mass(D, RHO)
    assert s.derived["eta_t_pp"] == pytest.approx(hand_eta_t(50.0, E_T, m / 2), rel=1e-12)
    # t_c depends on the normal law only
    assert s.derived["t_c_pp"] == pytest.approx(hand_t_c(K_N, E_N, m / 2), rel=1e-12)


def test_wall_section_overrides_only_walls():
    """[contact.wall] replaces the listed values for bead-wall pairs; bead-bead pairs keep [contact].

    A wall k_n without a wall k_t gives the wall k_t derived from the wall values (derived.py).
    """
    s = load(**{"contact.wall": {"k_n": 400.0, "friction": 0.5}})
    pp, pw = s.law_pp, s.law_pw
    assert (pp.k_n, pp.e_n, pp.e_t, pp.friction) == (K_N, E_N, E_T, MU)
    assert pp.k_t == pytest.approx(hand_k_t(K_N, E_N, E_T), rel=1e-12)
    assert (pw.k_n, pw.e_n, pw.e_t, pw.friction) == (400.0, E_N, E_T, 0.5)
    assert pw.k_t == pytest.approx(hand_k_t(400.0, E_N, E_T), rel=1e-12)
    m = hand_mass(D, RHO)
    assert s.derived["t_c_pp"] == pytest.approx(hand_t_c(K_N, E_N, m / 2), rel=1e-12)
    assert s.derived["t_c_pw"] == pytest.approx(hand_t_c(400.0, E_N, m), rel=1e-12)
    assert s.derived["eta_n_pw"] == pytest.approx(hand_eta_n(400.0, E_N, m), rel=1e-12)
    # k_n = 400 against a wall (m_eff = m) is stiffer than k_n = 100 for a pair (m_eff = m/2)
    assert s.derived["t_c_min"] == pytest.approx(s.derived["t_c_pw"], rel=1e-15)

    # only the friction: every other wall value, k_t included, is the bead one
    s2 = load(**{"contact.wall": {"friction": 0.2}, "contact.k_t": 40.0})
    assert s2.law_pw.friction == 0.2
    assert (s2.law_pw.k_n, s2.law_pw.k_t, s2.law_pw.e_n, s2.law_pw.e_t) == (K_N, 40.0, E_N, E_T)
    assert s2.law_pp.friction == MU


def test_defaults_are_filled():
    """Absent keys get the schema defaults; absent optional sections stay absent."""
    s = load_scene(text=scene_text(name=None))
    d = s.data
    assert d["domain"]["walls"] == ["x-", "x+", "y-", "y+", "z-"]  # all but z+
    assert d["domain"]["gravity"] == [0.0, 0.0, -9.81]
    assert d["particles"]["diameter_std"] == 0.0
    assert d["particles"]["seed"] == 0
    assert d["particles"]["fixed"] is False
    assert d["particles"]["velocity"] == [0.0, 0.0, 0.0]
    assert d["contact"]["k_t"] is None and s.law_pp.k_t > 0
    assert d["contact"]["max_overlap"] == 0.1
    assert d["contact"]["slots"] == 16
    assert d["time"]["dem_steps_per_collision"] == 20
    assert d["time"]["precision"] == "f64"
    assert d["time"]["dem_dt"] is None
    assert "output" in d and d["output"]["checkpoint_wall_seconds"] == 300.0
    for section in ("fluid", "intruder", "render"):
        assert not s.has(section)
    assert "wall" not in d["contact"]
    # output intervals default to end/100 and end/10
    dt = s.derived["dt"]
    assert s.derived["series_steps"] == max(1, round(0.005 / 100 / dt))
    assert s.derived["snapshot_steps"] == max(1, round(0.005 / 10 / dt))
    assert s.name == "scene"  # no name, no file: "scene"


def test_name_defaults_to_file_stem(tmp_path):
    """name absent: the scene file's stem."""
    p = tmp_path / "my_pair.toml"
    p.write_text(scene_text(name=None))
    assert load_scene(str(p)).name == "my_pair"
    p.write_text(scene_text(name="given"))
    assert load_scene(str(p)).name == "given"


def test_every_problem_is_reported_at_once():
    """Three independent errors (unknown key, out of range, wrong type) give three problems, each with its key path."""
    text = scene_text(**{"contact.frictoin": 0.1, "contact.e_n": 1.5, "domain.gravity": "down"})
    probs = problems_of(text)
    assert len(probs) == 3, probs
    joined = "\n".join(probs)
    assert "contact.frictoin: unknown key (did you mean 'friction'?)" in joined
    assert "contact.e_n = 1.5: must be in (0, 1]" in joined
    assert "domain.gravity = 'down': must be a list of 3 numbers" in joined
    # and SceneError's text lists every one of them
    with pytest.raises(SceneError) as info:
        load_scene(text=text)
    assert all(p in str(info.value) for p in probs)


def test_missing_sections_and_keys_are_all_reported():
    """Missing required sections and keys each get their own problem line."""
    data = copy.deepcopy(BASE)
    del data["time"]
    del data["contact"]["k_n"]
    del data["particles"]["density"]
    probs = problems_of(toml_text.dumps(data))
    assert len(probs) == 3, probs
    assert any(p.startswith("[time]: missing section") for p in probs)
    assert any(p.startswith("contact.k_n: missing") for p in probs)
    assert any(p.startswith("particles.density: missing") for p in probs)


@pytest.mark.parametrize("key, value, wrong, hint", [
    ("contact", "k_m", "contact.k_m", "'k_n'"),
    ("contact", "frictoin", "contact.frictoin", "'friction'"),
    ("domain", "sise", "domain.sise", "'size'"),
    ("time", "dem_steps_per_colision", "time.dem_steps_per_colision", "'dem_steps_per_collision'"),
    ("", "nmae", "nmae", "'name'"),
])
def test_did_you_mean_hint(key, value, wrong, hint):
    """A misspelt key is rejected with its path and the nearest allowed key (difflib, ratio >= 0.6)."""
    edits = {f"{key}.{value}" if key else value: 1.0}
    (msg,) = problems_of(scene_text(**edits))
    assert msg.startswith(f"{wrong}: unknown key (did you mean ")
    assert hint in msg


def test_misspelt_section_gets_a_hint_and_far_keys_list_the_allowed_ones():
    """A misspelt section gets "did you mean"; a key like nothing allowed lists the allowed keys."""
    data = copy.deepcopy(BASE)
    data["contacts"] = data.pop("contact")
    probs = problems_of(toml_text.dumps(data))
    assert "contacts: unknown key (did you mean 'contact'?)" in probs
    # without the misspelt table, the two beads lack the contact law they need
    del data["contacts"]
    (msg,) = problems_of(toml_text.dumps(data))
    assert msg.startswith("[contact]: missing section (required: this scene has 2 bead(s) and the walls ")
    assert "bead-bead, bead-wall contacts can happen" in msg
    (msg,) = problems_of(scene_text(**{"contact.zzzz": 1}))
    assert msg.startswith("contact.zzzz: unknown key (allowed: ")
    assert "k_n" in msg and "friction" in msg and "wall" in msg


@pytest.mark.parametrize("item, path, value", [
    ("contact.k_n=200", ["contact", "k_n"], 200),
    ("contact.k_n = 2.5e2", ["contact", "k_n"], 250.0),
    ("time.end=-1", ["time", "end"], -1),
    ("domain.size=[0.01, 0.01, 0.02]", ["domain", "size"], [0.01, 0.01, 0.02]),
    ("particles.positions=[[1e-3, 2e-3, 3e-3]]", ["particles", "positions"], [[1e-3, 2e-3, 3e-3]]),
    ('name="a b"', ["name"], "a b"),
    ("time.precision=f32", ["time", "precision"], "f32"),  # bare word: a string
    ("domain.walls=['z-']", ["domain", "walls"], ["z-"]),
    ("particles.fixed=true", ["particles", "fixed"], True),
    ("contact.wall.k_n=50", ["contact", "wall", "k_n"], 50),
    ("contact.wall={k_n = 50, friction = 0.2}", ["contact", "wall"], {"k_n": 50, "friction": 0.2}),
    ("name=a=b", ["name"], "a=b"),  # only the first '=' splits
])
def test_override_values_are_toml(item, path, value):
    """--set KEY=VALUE: the value is TOML (numbers, lists, strings, booleans, inline tables), bare words strings."""
    p, v = parse_override(item)
    assert p == path
    assert v == value
    assert type(v) is type(value)


def test_overrides_apply_and_are_validated():
    """Overrides change the scene (nested tables created as needed) and go through the same schema."""
    s = load_scene(text=scene_text(), overrides=["contact.k_n=400", "time.precision=f32",
                                                 "contact.wall.friction=0.3", "time.dem_steps_per_collision=40"])
    assert s.law_pp.k_n == 400.0 and isinstance(s.data["contact"]["k_n"], float)
    assert s.data["time"]["precision"] == "f32"
    assert s.law_pw.friction == 0.3 and s.law_pp.friction == MU
    m = hand_mass(D, RHO)
    assert s.derived["dt"] == pytest.approx(hand_t_c(400.0, E_N, m / 2) / 40.0, rel=1e-12)
    # the scene text as run carries the overrides
    again = toml_text.loads(s.text)
    assert again["contact"]["k_n"] == 400 and again["contact"]["wall"] == {"friction": 0.3}
    probs = problems_of(scene_text(), overrides=["contact.k_m=1", "time.precision=f16"])
    assert len(probs) == 2
    assert any("contact.k_m: unknown key (did you mean 'k_n'" in p for p in probs)
    assert any(p.startswith("time.precision = 'f16': must be one of 'f64', 'f32', 'mixed'") for p in probs)


@pytest.mark.parametrize("path", SCENES, ids=os.path.basename)
def test_toml_writer_round_trips_shipped_scenes(path):
    """toml_text.dumps then loads gives back the same dict for every shipped scene."""
    with open(path, "rb") as fh:
        data = toml_text.loads(fh.read().decode("utf-8"))
    assert toml_text.loads(toml_text.dumps(data)) == data


def test_toml_writer_round_trips_awkward_values():
    """dumps -> loads is the identity for nested tables, lists, floats (tiny, huge, inf), escapes and odd keys."""
    data = {
        "name": 'quote " back \\ tab \t newline \n cr \r ctl \x01 del \x7f unicode é',
        "domain": {"size": [1e-300, 1.5e300, 0.1], "gravity": [0.0, -0.0, -9.81], "walls": []},
        "particles": {"positions": [[0.1, 0.2, 0.3], [1, 2, 3]], "count": 12, "fixed": False},
        "contact": {"k_n": 100.0, "wall": {"k_n": 50.0, "deep": {"x": float("inf"), "y": float("-inf")}}},
        "only_subtables": {"a": {"b": 1}},
        "empty": {},
        "odd key": {"a.b": 1, "c d": "e"},
    }
    assert toml_text.loads(toml_text.dumps(data)) == data


def test_scene_text_round_trips_through_the_loader():
    """Scene.text (the TOML as run, stored in the run file) loads back to the same normalised scene."""
    s = load(**{"contact.wall": {"e_n": 0.8}})
    s2 = load_scene(text=s.text, name=s.name)
    assert s2.data == s.data
    assert s2.derived["dt"] == s.derived["dt"]


def test_derived_quantities_go_to_the_run_file_attributes():
    """derived_attrs gives flat SI attributes (what cmd_run stores as derived.* in run.h5)."""
    s = load()
    a = derived_attrs(s)
    for k in ("t_c_pp", "t_c_pw", "t_c_min", "dt", "eta_n_pp", "eta_t_pp", "eta_n_pw", "eta_t_pw",
              "memory_bytes", "n_beads", "law_pp.k_t", "law_pw.k_t", "law_pp.k_n", "law_pp.e_n"):
        assert k in a, k
    assert a["law_pp.k_t"] == s.law_pp.k_t
    assert a["dt"] == s.derived["dt"]
    assert a["memory_bytes"] > 0


def test_check_prints_the_derived_quantities(tmp_path, capsys):
    """`dpib check` exits 0 and prints t_c, dt, k_t, eta_n, eta_t and the memory estimate."""
    p = tmp_path / "pair.toml"
    p.write_text(scene_text())
    rc = cli.main(["check", str(p)])
    out, err = capsys.readouterr()
    assert rc == 0, err
    assert err == ""
    sc = load_scene(str(p))
    assert out.startswith(describe(sc) + "\n")  # the scene's report, then the host's memory at a flush
    from dpib_taichi.output.space import host_bytes
    assert out.rstrip().splitlines()[-1].startswith(f"host memory      {host_bytes(sc) / 2**20:.3g} MiB")
    assert "k_t = 32.13 N/m" in out
    assert "t_c = 8.986e-05 s" in out
    assert "eta_n = 5.546e-05 kg/s" in out
    assert "eta_t = 0.0005768 kg/s" in out
    assert "dt = 4.493e-06 s = t_c,min / 20" in out
    assert "memory estimate" in out and "MiB" in out
    assert "beads            2" in out
    assert not list(tmp_path.glob("*.h5")) and not (tmp_path / "runs").exists()


def test_check_applies_overrides(tmp_path, capsys):
    """`dpib check --set` prints the numbers of the overridden scene."""
    p = tmp_path / "pair.toml"
    p.write_text(scene_text())
    assert cli.main(["check", str(p), "--set", "time.dem_steps_per_collision=40"]) == 0
    assert "t_c,min / 40" in capsys.readouterr().out


@pytest.mark.parametrize("path", SCENES, ids=os.path.basename)
def test_shipped_scenes_check(path, capsys):
    """Every shipped scene passes validation and `dpib check` prints its numbers."""
    assert cli.main(["check", path]) == 0
    out = capsys.readouterr().out
    assert "DEM step" in out and "memory estimate" in out


def test_check_validates_every_point_of_a_sweep_file(capsys):
    """`dpib check` on a sweep file (scenes/paper/sweep.toml) validates all 13 points' scenes."""
    assert cli.main(["check", os.path.join(ROOT, "scenes", "paper", "sweep.toml")]) == 0
    out = capsys.readouterr().out
    assert "13 point(s)" in out and "all valid" in out and "DEM step" in out


# ---- periodic boxes: what they refuse ----------------------------------------------------------

PERIODIC_BASE = {
    "domain": {"size": [0.004, 0.004, 0.004], "periodic": ["x", "y"]},
    "particles": {"diameter": 5e-4, "density": 2500.0, "count": 20},
    "contact": {"k_n": 100.0, "e_n": 0.97, "e_t": 0.33, "friction": 0.1},
    "time": {"end": 0.001},
}


@pytest.mark.parametrize("edit, expect", [
    ({"domain": {"walls": ["x-", "x+", "z-"]}}, "domain.walls"),
    ({"intruder": {"diameter": 0.001, "density": 7800.0, "position": [0.002, 0.002, 0.003]}}, "domain.periodic"),
    ({"fluid": {"density": 1.2, "viscosity": 1.8e-5, "cells": [1, 2, 2]}}, "fluid.cells"),
    ({"domain": {"size": [0.0015, 0.004, 0.004]}}, "a periodic axis must be at least 3 neighbour cells"),
    ({"particles": {"lattice": "fcc"}}, "particles.lattice"),
])
def test_periodic_scene_refusals(edit, expect):
    data = {k: dict(v) for k, v in PERIODIC_BASE.items()}
    for sec, vals in edit.items():
        data.setdefault(sec, {}).update(vals)
    with pytest.raises(SceneError) as exc:
        load_scene(text=toml_text.dumps(data), name="bad")
    print(exc.value)
    assert expect in str(exc.value)


def test_beads_cut_by_a_wall_are_refused():
    # a bead of a periodic bed sits across the seam at x = 0; in a walled box it is cut by x-
    data = {"domain": {"size": [0.004, 0.004, 0.004]},
            "particles": {"diameter": 5e-4, "density": 2500.0,
                          "positions": [[0.00002, 0.002, 0.002], [0.002, 0.002, 0.002]]},
            "contact": {"k_n": 100.0, "e_n": 0.97, "e_t": 0.33, "friction": 0.1},
            "time": {"end": 0.001}}
    with pytest.raises(SceneError) as exc:
        load_scene(text=toml_text.dumps(data), name="cut")
    print(exc.value)
    assert "overlap the wall x-" in str(exc.value) and "bead 0" in str(exc.value)
    data["domain"]["periodic"] = ["x"]  # the same beads in a box periodic in x: accepted
    assert load_scene(text=toml_text.dumps(data), name="cut").beads.n == 2
