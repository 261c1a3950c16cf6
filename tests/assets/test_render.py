"""Textures render the right way up (OBJ v = 1 is the image's top row) and colours survive.

Renders in a subprocess with MUJOCO_GL=egl (the backend must be chosen before mujoco is
imported); skipped where no EGL is available.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from crayon_jax.assets import convert, meshes

URDF = """<robot name="t"><link name="base"/><link name="l"><visual><geometry>
<mesh filename="textured_objs/q.obj"/></geometry></visual></link>
<joint name="j" type="fixed"><parent link="base"/><child link="l"/></joint></robot>"""

# a 1 x 1 x 0.1 slab whose -x face carries the texture with v = 1 at the top (z = +0.5)
OBJ = """mtllib q.mtl
usemtl m
v 0 -0.5 -0.5
v 0 0.5 -0.5
v 0 0.5 0.5
v 0 -0.5 0.5
v 0.1 -0.5 -0.5
v 0.1 0.5 -0.5
v 0.1 0.5 0.5
v 0.1 -0.5 0.5
vt 0 0
vt 1 0
vt 1 1
vt 0 1
f 1/1 4/4 3/3 2/2
f 5/1 6/2 7/3 8/4
f 1/1 2/2 6/2 5/1
f 4/4 8/4 7/3 3/3
f 1/1 5/1 8/4 4/4
f 2/2 3/3 7/3 6/2
"""

RENDER = """
import json, sys, mujoco
spec = mujoco.MjSpec.from_file(sys.argv[1])
spec.worldbody.add_light(pos=[-3, 0, 0], dir=[1, 0, 0], diffuse=[1, 1, 1])
m = spec.compile(); d = mujoco.MjData(m); mujoco.mj_forward(m, d)
r = mujoco.Renderer(m, 64, 64)
cam = mujoco.MjvCamera(); cam.lookat[:] = 0; cam.distance = 2; cam.azimuth = 0; cam.elevation = 0
r.update_scene(d, cam); px = r.render()
print(json.dumps({"top": px[20, 32].tolist(), "bottom": px[44, 32].tolist()}))
"""


def test_texture_orientation(tmp_path):
    from PIL import Image

    o = tmp_path / "ds" / "tex"
    (o / "textured_objs").mkdir(parents=True)
    (o / "images").mkdir()
    img = np.zeros((32, 32, 3), np.uint8)
    img[:16] = (255, 0, 0)  # top rows red
    img[16:] = (0, 0, 255)
    Image.fromarray(img).save(o / "images" / "t.jpg")
    (o / "textured_objs" / "q.mtl").write_text("newmtl m\nKd 1 1 1\nmap_Kd ../images/t.jpg\n")
    (o / "textured_objs" / "q.obj").write_text(OBJ)
    (o / "mobility.urdf").write_text(URDF)
    cfg = convert.ConvertConfig(hull=meshes.HullConfig(method="parts"), check_stability=False)
    rec = convert.convert_object(o, tmp_path / "out", cfg)
    assert rec["status"] == "ok", rec["skip_reason"]
    assert rec["n_textures"] == 1
    env = dict(os.environ, MUJOCO_GL="egl")
    r = subprocess.run(
        [sys.executable, "-c", RENDER, str(tmp_path / "out" / rec["xml_path"])],
        capture_output=True,
        text=True,
        env=env,
        cwd=Path(__file__).resolve().parents[2],
    )
    if r.returncode != 0:
        pytest.skip(f"no EGL rendering here: {r.stderr.strip().splitlines()[-1:]}")
    px = json.loads(r.stdout.strip().splitlines()[-1])
    assert px["top"][0] > 200 and px["top"][2] < 50, px  # red on top, as in the image
    assert px["bottom"][2] > 200 and px["bottom"][0] < 50, px
