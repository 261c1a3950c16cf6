"""Fixtures for the asset-converter tests: a hand-made door/drawer/knob object written to tmp.

`make_object(root, oid)` copies `data/door_drawer.urdf` (+ semantics/meta) into `root/oid/` and
generates its meshes with trimesh: a solid cabinet box (Kd colour), a textured door (JPG texture
in `images/`, referenced as `../images/wood.jpg` like PartNet), a drawer and a knob.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import trimesh

DATA = Path(__file__).parent / "data"
REPO = Path(__file__).resolve().parents[2]
PARTNET = REPO.parent / "shared" / "partnet_mobility"


def write_obj(path: Path, mesh: trimesh.Trimesh, mtl: str | None = None, uv=None):
    """Write `mesh` as OBJ with an optional `mtllib`/`usemtl` and per-vertex texcoords."""
    lines = []
    if mtl:
        lines += [f"mtllib {mtl}.mtl", f"usemtl {mtl}_mat"]
    lines += [f"v {x} {y} {z}" for x, y, z in mesh.vertices]
    f = mesh.faces + 1
    if uv is not None:
        lines += [f"vt {u} {v}" for u, v in uv]
        lines += [f"f {a}/{a} {b}/{b} {c}/{c}" for a, b, c in f]
    else:
        lines += [f"f {a} {b} {c}" for a, b, c in f]
    path.write_text("\n".join(lines) + "\n")


def box(lo, hi) -> trimesh.Trimesh:
    """Axis-aligned box mesh from corner `lo` [3] to `hi` [3]."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return trimesh.creation.box(
        extents=hi - lo, transform=trimesh.transformations.translation_matrix((lo + hi) / 2)
    )


def make_object(root: Path, oid: str = "fixture") -> Path:
    """Write the fixture object to `root/oid/` and return that folder."""
    d = Path(root) / oid
    (d / "textured_objs").mkdir(parents=True)
    (d / "images").mkdir()
    shutil.copy(DATA / "door_drawer.urdf", d / "mobility.urdf")
    shutil.copy(DATA / "semantics.txt", d / "semantics.txt")
    shutil.copy(DATA / "meta.json", d / "meta.json")
    t = d / "textured_objs"
    from PIL import Image

    img = np.zeros((16, 16, 3), np.uint8)
    img[:, :8] = (200, 120, 40)
    img[:, 8:] = (90, 50, 20)
    Image.fromarray(img).save(d / "images" / "wood.jpg")
    (t / "cab.mtl").write_text("newmtl cab_mat\nKd 0.2 0.4 0.8\nd 1\n")
    (t / "door.mtl").write_text("newmtl door_mat\nKd 1 1 1\nmap_Kd ../images/wood.jpg\n")
    write_obj(t / "cabinet.obj", box([-0.4, -0.3, -0.25], [0.4, 0.3, 0.25]), "cab")
    door = box([-0.4, -0.3, 0.26], [0.0, 0.3, 0.28])
    uv = (door.vertices[:, :2] - door.vertices[:, :2].min(0)) / np.ptp(door.vertices[:, :2], 0)
    write_obj(t / "door.obj", door, "door", uv)
    write_obj(t / "drawer.obj", box([0.05, -0.25, -0.2], [0.35, 0.0, 0.26]))
    knob = trimesh.creation.cylinder(radius=0.03, height=0.04, sections=12)
    knob.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    write_obj(t / "knob.obj", knob)
    return d


@pytest.fixture
def make_obj():
    """The `make_object(root, oid)` helper, for tests that build several objects."""
    return make_object


@pytest.fixture
def fixture_obj(tmp_path) -> Path:
    """A fresh fixture object folder `tmp_path/ds/fixture`."""
    return make_object(tmp_path / "ds")
