"""XDMF sidecar and LAMMPS dump of a run file (dpib_taichi.output.export).

Reference: a synthetic run file written here with h5py in the run-file layout
(docs/runfile.md): 3 snapshots of 7 beads, one with a fluid group of 2 x 3 x 4
cells. The XDMF parses (xml.etree), has one temporal collection per phase and
every DataItem's "file:/path" names a dataset of the run file whose shape and
precision match its Dimensions; the LAMMPS dump reads back to the exact
positions, velocities and radii (17 significant digits).
"""
import xml.etree.ElementTree as ET

import h5py
import numpy as np
import pytest

from dpib_taichi.output.export import ExportError, read_lammps_dump, write_lammps_dump, write_xdmf

BOX = (0.004, 0.005, 0.008)
SCENE = f'name = "syn"\n[domain]\nsize = [{BOX[0]}, {BOX[1]}, {BOX[2]}]\n'


@pytest.fixture(scope="module")
def run_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("export") / "run.h5"
    rng = np.random.default_rng(3)
    with h5py.File(path, "w") as f:
        f.attrs["scene"] = SCENE
        f.create_group("series")
        snaps = f.create_group("snapshots")
        for k, step in enumerate((0, 250, 500)):
            g = snaps.create_group(f"{step:06d}")
            g.attrs["time"] = step * 1e-5
            p = g.create_group("particles")
            p["position"] = rng.uniform(0, 1, (7, 3)) * BOX
            p["velocity"] = rng.normal(size=(7, 3))
            p["angular_velocity"] = rng.normal(size=(7, 3))
            p["radius"] = rng.uniform(2e-4, 3e-4, 7)
            if k == 2:
                fl = g.create_group("fluid")
                fl["voidage"] = rng.uniform(0.3, 1, (2, 3, 4))
                fl["pressure"] = rng.normal(size=(2, 3, 4))
                fl["velocity"] = rng.normal(size=(2, 3, 4, 3))
    return path


def test_xdmf_paths_and_shapes_match(run_file, tmp_path):
    out = write_xdmf(run_file, tmp_path / "sub" / "run.xdmf")
    root = ET.parse(out).getroot()
    assert root.tag == "Xdmf"
    cols = root.findall("./Domain/Grid")
    assert [c.get("Name") for c in cols] == ["particles", "fluid"]
    assert all(c.get("GridType") == "Collection" and c.get("CollectionType") == "Temporal" for c in cols)
    parts = cols[0].findall("Grid")
    assert len(parts) == 3
    assert [float(g.find("Time").get("Value")) for g in parts] == [0.0, 250e-5, 500e-5]
    for g in parts:
        topo = g.find("Topology")
        assert topo.get("TopologyType") == "Polyvertex" and topo.get("NumberOfElements") == "7"
        assert {a.get("Name") for a in g.findall("Attribute")} == {"velocity", "angular_velocity", "radius"}
    fgrid, = cols[1].findall("Grid")
    topo = fgrid.find("Topology")
    assert topo.get("TopologyType") == "3DCoRectMesh" and topo.get("Dimensions") == "3 4 5"
    origin, spacing = fgrid.findall("Geometry/DataItem")
    assert np.allclose([float(a) for a in spacing.text.split()], np.array(BOX) / (2, 3, 4))
    assert {a.get("Name") for a in fgrid.findall("Attribute")} == {"voidage", "pressure", "velocity"}
    items = [e for e in root.iter("DataItem") if e.get("Format") == "HDF"]
    assert len(items) == 3 * 4 + 3
    with h5py.File(run_file, "r") as f:
        for e in items:
            fname, dpath = e.text.strip().split(":", 1)
            assert (out.parent / fname).resolve() == run_file.resolve()
            ds = f[dpath]
            assert tuple(int(s) for s in e.get("Dimensions").split()) == ds.shape, dpath
            assert int(e.get("Precision")) == ds.dtype.itemsize
            assert e.get("NumberType") == "Float"


def test_lammps_dump_round_trip(run_file, tmp_path):
    out = write_lammps_dump(run_file, tmp_path / "run.dump")
    frames = read_lammps_dump(out)
    assert [fr["timestep"] for fr in frames] == [0, 250, 500]
    with h5py.File(run_file, "r") as f:
        for fr, name in zip(frames, sorted(f["snapshots"])):
            p = f["snapshots"][name]["particles"]
            assert fr["columns"] == ["id", "type", "radius", "x", "y", "z", "vx", "vy", "vz"]
            a = fr["atoms"]
            assert np.array_equal(a[:, 0], np.arange(1, 8)) and np.all(a[:, 1] == 1)
            assert np.array_equal(a[:, 3:6], p["position"][...])
            assert np.array_equal(a[:, 6:9], p["velocity"][...])
            assert np.array_equal(a[:, 2], p["radius"][...])
            assert np.array_equal(fr["box"], np.column_stack([np.zeros(3), BOX]))


def test_missing_and_empty_run_files(tmp_path):
    with pytest.raises(ExportError, match="no such run file"):
        write_xdmf(tmp_path / "none.h5")
    empty = tmp_path / "empty.h5"
    with h5py.File(empty, "w") as f:
        f.create_group("snapshots")
    with pytest.raises(ExportError, match="no snapshots"):
        write_lammps_dump(empty)


def test_xdmf_of_a_run_folder_points_at_the_snapshot_files(tmp_path):
    """A run folder as RunWriter writes it (snapshots in snapshots/NNNNNN.h5, linked from run.h5):
    every DataItem names a snapshot file (not run.h5, whose external links an XDMF reader may not
    follow) and a dataset in it of the DataItem's shape; the LAMMPS dump reads through the links."""
    from dpib_taichi.output.runfile import RunWriter
    rng = np.random.default_rng(4)
    run = tmp_path / "run" / "run.h5"
    run.parent.mkdir()
    w = RunWriter(str(run), dict(scene=SCENE))
    pos = {}
    for step in (0, 250):
        pos[step] = rng.uniform(0, 1, (5, 3)) * BOX
        w.add_snapshot(step, step * 1e-5, {"particles": dict(position=pos[step], velocity=np.zeros((5, 3)),
                                                             radius=np.full(5, 2e-4)),
                                           "fluid": dict(voidage=rng.uniform(0.3, 1, (2, 3, 4)))})
        w.flush(None, dict(sim_time=step * 1e-5))
    out = write_xdmf(run, tmp_path / "x" / "run.xdmf")
    items = [e for e in ET.parse(out).getroot().iter("DataItem") if e.get("Format") == "HDF"]
    assert len(items) == 2 * 3 + 2
    for e in items:
        fname, dpath = e.text.strip().split(":", 1)
        target = (out.parent / fname).resolve()
        assert target.parent == (run.parent / "snapshots").resolve() and target.suffix == ".h5", fname
        with h5py.File(target, "r") as f:
            assert tuple(int(s) for s in e.get("Dimensions").split()) == f[dpath].shape, dpath
    frames = read_lammps_dump(write_lammps_dump(run, tmp_path / "run.dump"))
    assert [fr["timestep"] for fr in frames] == [0, 250]
    assert np.array_equal(frames[1]["atoms"][:, 3:6], pos[250])
