"""Run files for other tools: an XDMF sidecar (ParaView, VisIt) and a LAMMPS text dump (OVITO).

XDMF (:func:`write_xdmf`): an XML file next to the run file that describes
the snapshots without copying them; every DataItem points at the file that
holds the data, in place: ``snapshots/NNNNNN.h5:/particles/position`` for a
snapshot file of a run folder (an XDMF reader does not follow HDF5 external
links reliably, so not through run.h5's link), ``bed.h5:/snapshots/NNNNNN/...``
for a snapshot inside the file itself (a path relative to the XDMF file's folder). One temporal collection ``particles`` over the
snapshots: a Polyvertex topology (one vertex per bead), XYZ geometry from
``particles/position`` and node attributes ``velocity``, ``angular_velocity``
(vectors) and ``radius`` (scalar). When snapshots hold ``fluid/`` groups, a
second temporal collection ``fluid``: a 3DCoRectMesh of (nx+1, ny+1, nz+1)
nodes with cell attributes (every ``fluid/`` dataset of shape (nx, ny, nz) or
(nx, ny, nz, 3)). XDMF lists structured dimensions slowest axis first and
calls that axis Z; our arrays are (nx, ny, nz) with z fastest, so Dimensions,
Origin and spacing are written in our (x, y, z) order and a reader shows the
grid with its x and z axes exchanged (the data are not transposed, to keep
them in place). The cell size is the box size over the cell counts.

LAMMPS dump (:func:`write_lammps_dump`): one text frame per snapshot,

    ITEM: TIMESTEP / step
    ITEM: NUMBER OF ATOMS / n
    ITEM: BOX BOUNDS ff ff ff / 0 Lx / 0 Ly / 0 Lz
    ITEM: ATOMS id type radius x y z vx vy vz

with id = bead index + 1 (particle-id order), type 1, SI units, values with
17 significant digits (exact round trip of float64). :func:`read_lammps_dump`
reads it back.
"""
from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

FORMATS = ("xdmf", "lammps-dump")
PARTICLE_ATTRIBUTES = (("velocity", "Vector"), ("angular_velocity", "Vector"), ("radius", "Scalar"))


class ExportError(Exception):
    """The run file cannot be exported (missing, no snapshots)."""


def _open(path):
    import h5py

    path = Path(path)
    if not path.is_file():
        raise ExportError(f"{path}: no such run file")
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise ExportError(f"{path}: not a readable HDF5 file ({exc})") from None
    if "snapshots" not in f or not len(f["snapshots"]):
        f.close()
        raise ExportError(f"{path}: the run file holds no snapshots")
    return f


def _box(f) -> tuple:
    from ..scene import toml_text

    text = f.attrs.get("scene")
    if text is not None:
        try:
            return tuple(float(a) for a in toml_text.loads(str(text))["domain"]["size"])
        except (KeyError, TypeError, ValueError, toml_text.TOMLDecodeError):
            pass
    # no stored scene: the bounding box of the first snapshot
    first = f["snapshots"][sorted(f["snapshots"].keys())[0]]["particles"]
    x, r = np.asarray(first["position"]), np.asarray(first["radius"])
    return tuple(float(a) for a in np.max(x + r[:, None], axis=0))


def _data_item(parent, ds, ref: str):
    dt = ds.dtype
    kind = "Float" if dt.kind == "f" else ("UInt" if dt.kind == "u" else "Int")
    e = ET.SubElement(parent, "DataItem", Dimensions=" ".join(str(s) for s in ds.shape),
                      NumberType=kind, Precision=str(dt.itemsize), Format="HDF")
    e.text = ref
    return e


def write_xdmf(run_path, out=None) -> Path:
    """Write the XDMF sidecar of a run file (default ``<run>.xdmf`` beside it); returns its path."""
    run_path = Path(run_path)
    out = Path(out) if out is not None else run_path.with_suffix(".xdmf")
    from .runfile import snapshot_sources

    where = out.resolve().parent
    root = ET.Element("Xdmf", Version="3.0")
    dom = ET.SubElement(root, "Domain")
    with _open(run_path) as f:
        box = _box(f)
        snaps = f["snapshots"]
        names = sorted(snaps.keys())
        sources = snapshot_sources(f)
        pcol = ET.SubElement(dom, "Grid", Name="particles", GridType="Collection", CollectionType="Temporal")
        fcol = None
        for name in names:
            g = snaps[name]
            t = float(g.attrs.get("time", 0.0))
            src, inner = sources[name]
            base = f"{os.path.relpath(src, where)}:{inner.rstrip('/')}"
            if "particles" in g:
                p = g["particles"]
                n = int(p["position"].shape[0])
                grid = ET.SubElement(pcol, "Grid", Name=f"particles_{name}", GridType="Uniform")
                ET.SubElement(grid, "Time", Value=repr(t))
                ET.SubElement(grid, "Topology", TopologyType="Polyvertex", NumberOfElements=str(n),
                              NodesPerElement="1")
                geo = ET.SubElement(grid, "Geometry", GeometryType="XYZ")
                _data_item(geo, p["position"], f"{base}/particles/position")
                for a, kind in PARTICLE_ATTRIBUTES:
                    if a in p:
                        at = ET.SubElement(grid, "Attribute", Name=a, AttributeType=kind, Center="Node")
                        _data_item(at, p[a], f"{base}/particles/{a}")
            if "fluid" in g and len(g["fluid"]):
                fl = g["fluid"]
                cells = None
                for k in fl:
                    shp = fl[k].shape
                    if len(shp) >= 3:
                        cells = tuple(int(s) for s in shp[:3])
                        break
                if cells is None:
                    continue
                if fcol is None:
                    fcol = ET.SubElement(dom, "Grid", Name="fluid", GridType="Collection",
                                         CollectionType="Temporal")
                grid = ET.SubElement(fcol, "Grid", Name=f"fluid_{name}", GridType="Uniform")
                ET.SubElement(grid, "Time", Value=repr(t))
                ET.SubElement(grid, "Topology", TopologyType="3DCoRectMesh",
                              Dimensions=" ".join(str(c + 1) for c in cells))
                geo = ET.SubElement(grid, "Geometry", GeometryType="ORIGIN_DXDYDZ")
                o = ET.SubElement(geo, "DataItem", Dimensions="3", NumberType="Float", Precision="8",
                                  Format="XML")
                o.text = "0 0 0"
                h = ET.SubElement(geo, "DataItem", Dimensions="3", NumberType="Float", Precision="8",
                                  Format="XML")
                h.text = " ".join(repr(box[i] / cells[i]) for i in range(3))
                for k in sorted(fl):
                    shp = fl[k].shape
                    if tuple(shp[:3]) != cells or len(shp) not in (3, 4) or (len(shp) == 4 and shp[3] != 3):
                        continue
                    at = ET.SubElement(grid, "Attribute", Name=k, Center="Cell",
                                       AttributeType="Vector" if len(shp) == 4 else "Scalar")
                    _data_item(at, fl[k], f"{base}/fluid/{k}")
    ET.indent(root)
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out, "wb") as fh:
        fh.write(b'<?xml version="1.0" ?>\n<!DOCTYPE Xdmf SYSTEM "Xdmf.dtd" []>\n')
        fh.write(ET.tostring(root, encoding="utf-8"))
        fh.write(b"\n")
    return out


def write_lammps_dump(run_path, out=None) -> Path:
    """Write every snapshot as a LAMMPS text dump frame (default ``<run>.dump``); returns its path."""
    run_path = Path(run_path)
    out = Path(out) if out is not None else run_path.with_suffix(".dump")
    out.parent.mkdir(parents=True, exist_ok=True)
    with _open(run_path) as f, open(out, "w") as fh:
        box = _box(f)
        snaps = f["snapshots"]
        for name in sorted(snaps.keys()):
            g = snaps[name]
            if "particles" not in g:
                continue
            p = g["particles"]
            x = np.asarray(p["position"], dtype=np.float64)
            v = np.asarray(p["velocity"], dtype=np.float64) if "velocity" in p else np.zeros_like(x)
            r = np.asarray(p["radius"], dtype=np.float64)
            n = x.shape[0]
            try:
                step = int(name)
            except ValueError:
                step = 0
            fh.write(f"ITEM: TIMESTEP\n{step}\nITEM: NUMBER OF ATOMS\n{n}\n"
                     "ITEM: BOX BOUNDS ff ff ff\n")
            for L in box:
                fh.write(f"0 {L!r}\n")
            fh.write("ITEM: ATOMS id type radius x y z vx vy vz\n")
            cols = np.column_stack([r, x, v])
            ids = np.arange(1, n + 1)
            np.savetxt(fh, np.column_stack([ids, np.ones(n), cols]),
                       fmt=["%d", "%d"] + ["%.17g"] * 7)
    return out


def read_lammps_dump(path) -> list[dict]:
    """Frames of a LAMMPS text dump: [{"timestep", "box" (3, 2), "columns", "atoms" (n, k)}, ...]."""
    frames = []
    with open(path) as fh:
        lines = fh.read().splitlines()
    i = 0
    while i < len(lines):
        if lines[i].startswith("ITEM: TIMESTEP"):
            step = int(lines[i + 1])
            n = int(lines[i + 3])
            box = np.array([[float(a) for a in lines[i + 5 + k].split()[:2]] for k in range(3)])
            cols = lines[i + 8].split()[2:]
            atoms = np.array([[float(a) for a in ln.split()] for ln in lines[i + 9: i + 9 + n]]).reshape(n, len(cols))
            frames.append(dict(timestep=step, box=box, columns=cols, atoms=atoms))
            i += 9 + n
        else:
            i += 1
    return frames


def export(run_path, fmt: str, out=None) -> Path:
    if fmt == "xdmf":
        return write_xdmf(run_path, out)
    if fmt == "lammps-dump":
        return write_lammps_dump(run_path, out)
    raise ExportError(f"--format {fmt}: not one of {', '.join(FORMATS)}")
