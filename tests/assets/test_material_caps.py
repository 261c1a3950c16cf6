"""Objects over the renderer's texture/material limits (KitchenPot 100038 has 1117 textures;
MuJoCo renders at most 1000): the cap rule of ``mjcf.plan_materials`` on a small case."""

import mujoco
import numpy as np
import pytest
import trimesh
from PIL import Image

from crayon_jax.assets import convert, meshes, mjcf


def _visual(tex, rgba=(1.0, 1.0, 1.0, 1.0), size=1.0):
    box = trimesh.creation.box(extents=[size, size, 0.1])
    uv = np.asarray(box.vertices)[:, :2] / size + 0.5
    return meshes.VisualMesh(np.asarray(box.vertices), np.asarray(box.faces), uv,
                             meshes.Material(rgba, None if tex is None else str(tex)))


def _png(path, colour):
    Image.fromarray(np.full((4, 4, 3), colour, np.uint8)).save(path)
    return path


def test_under_the_caps_nothing_changes(tmp_path):
    red = _png(tmp_path / "r.png", (255, 0, 0))
    vis = {"a": [_visual(red), _visual(None, (0, 1, 0, 1))]}
    plan = mjcf.plan_materials(vis, max_textures=4, max_materials=4)
    assert plan.notes == ()
    assert plan.of == {("a", 0): ("a_vis0_mat", (1.0, 1.0, 1.0, 1.0), str(red)),
                       ("a", 1): ("a_vis1_mat", (0, 1, 0, 1), None)}


def test_cap_rule_dedupes_keeps_largest_and_uses_mean_colour(tmp_path):
    red = _png(tmp_path / "r.png", (255, 0, 0))
    red2 = _png(tmp_path / "r2.png", (255, 0, 0))  # same pixels, another file
    blue = _png(tmp_path / "b.png", (0, 0, 255))
    grey = _png(tmp_path / "g.png", (128, 128, 128))
    vis = {"a": [_visual(red, size=2.0), _visual(red2, size=2.0), _visual(blue, size=1.0)],
           "b": [_visual(grey, (1.0, 0.5, 1.0, 1.0), size=0.5), _visual(None, (0, 1, 0, 1)),
                 _visual(None, (0, 1, 0, 1))]}
    # 4 files, 3 distinct images; cap 2: red (two 2 m panels) and blue (1 m) cover the most
    plan = mjcf.plan_materials(vis, max_textures=2, max_materials=4)
    of = plan.of
    assert of[("a", 0)] == of[("a", 1)] == ("mat0", (1.0, 1.0, 1.0, 1.0), str(red))
    assert of[("a", 2)][2] == str(blue)
    name, rgba, tex = of[("b", 0)]
    assert tex is None  # the smallest texture became its mean colour x the material rgba
    np.testing.assert_allclose(rgba, (128 / 255, 0.5 * 128 / 255, 128 / 255, 1.0))
    assert of[("b", 1)][0] == of[("b", 2)][0]  # same colour, one material
    assert len({v[0] for v in of.values()}) == 4
    assert any("became their mean colour" in n for n in plan.notes)
    with pytest.raises(meshes.MeshError, match="cannot render"):
        mjcf.plan_materials(vis, max_textures=2, max_materials=3)


def test_converted_object_under_the_caps_loads(fixture_obj, tmp_path):
    """The fixture (1 texture, 4 visual meshes) converted with caps 0 textures / 3 materials:
    the model has no texture and 3 materials, and the record says why."""
    cfg = convert.ConvertConfig(hull=meshes.HullConfig(method="parts"),
                                mjcf=mjcf.MjcfConfig(max_textures=0, max_materials=3),
                                check_stability=False)
    rec = convert.convert_object(fixture_obj, tmp_path / "out", cfg)
    assert rec["status"] == "ok", rec["skip_reason"]
    m = mujoco.MjModel.from_xml_path(str(tmp_path / "out" / rec["xml_path"]))
    assert (m.ntex, m.nmat) == (0, 3) and rec["n_textures"] == 0
    assert any("renderer cap rule" in w for w in rec["warnings"])
    cfg = convert.ConvertConfig(hull=cfg.hull, check_stability=False,
                                mjcf=mjcf.MjcfConfig(max_textures=0, max_materials=2))
    rec = convert.convert_object(fixture_obj, tmp_path / "out2", cfg)
    assert rec["status"] == "skipped" and "cannot render" in rec["skip_reason"]
