"""Tiny converted objects written by the tests themselves (no dataset): a hinged door whose
collision hulls are given point sets, and a compile counter."""

import contextlib
import json

import numpy as np
from jax import monitoring

from crayon_jax.sim import partnet

# A 30 x 60 x 2 cm panel.
BOX = np.array([[x, y, z] for x in (0, 0.3) for y in (-0.3, 0.3) for z in (0, 0.02)])


def write_hinge_asset(root, hulls, oid="deg", bare_joint=None):
    """A door on a hinge whose collision hulls are ``hulls`` (name -> points), as a converted
    object folder (``object.xml`` + ``record.json``) that ``partnet.load_asset`` reads.
    ``bare_joint``: also a slide joint of that name moving a link without collision hulls
    (a joint whose scene cannot be built)."""

    def mesh(name, pts):
        return f'<mesh name="{name}" vertex="{" ".join(f"{v:.9g}" for v in np.ravel(pts))}"/>'

    def geom(name):
        return (f'<geom name="{name}" type="mesh" mesh="{name}" group="3" contype="0" '
                'conaffinity="0" density="0"/>')

    bare = "" if bare_joint is None else f"""<body name="bare" pos="0 0 0.5">
          <inertial pos="0 0 0" mass="1" diaginertia="0.01 0.01 0.01"/>
          <joint name="{bare_joint}" type="slide" axis="1 0 0" range="0 0.2" damping="10"/>
        </body>"""
    xml = f"""<mujoco model="degenerate"><asset>{mesh("base_hull0", BOX - [0.35, 0, 0])}
      {"".join(mesh(n, p) for n, p in hulls.items())}</asset><worldbody>
      <body name="base"><inertial pos="0 0 0" mass="5" diaginertia="0.05 0.05 0.05"/>
        {geom("base_hull0")}
        <body name="door" pos="0 0 0.1">
          <inertial pos="0 0 0" mass="1" diaginertia="0.01 0.01 0.01"/>
          <joint name="hinge" type="hinge" axis="0 0 1" range="0 1.5" damping="10"/>
          {"".join(geom(n) for n in hulls)}
        </body>{bare}</body></worldbody></mujoco>"""
    d = root / oid
    d.mkdir(parents=True)
    (d / "object.xml").write_text(xml)
    rec = dict(id=oid, status="ok", category="Door", xml_path=f"{oid}/object.xml",
               joints=[dict(name="hinge", type="revolute", child_link="door",
                            parent_link="base")])
    if bare_joint is not None:
        rec["joints"].append(dict(name=bare_joint, type="prismatic", child_link="bare",
                                  parent_link="base"))
    (d / "record.json").write_text(json.dumps(rec))
    return partnet.load_asset(root, oid)



_COMPILES: list[str] = []
monitoring.register_event_duration_secs_listener(
    lambda name, *_, **__: _COMPILES.append(name)
    if name == "/jax/core/compile/backend_compile_duration" else None)
# A program the persistent compile cache holds (the suite runs with one: tests/conftest.py) is
# loaded instead of compiled: it is counted as built all the same.
monitoring.register_event_listener(
    lambda name, **__: _COMPILES.append(name)
    if name == "/jax/compilation_cache/cache_hits" else None)


@contextlib.contextmanager
def count_compiles():
    """Counts the XLA programs built inside the block, compiled or loaded from the persistent
    compile cache: ``with count_compiles() as n: ...; n()``."""
    start = len(_COMPILES)
    yield lambda: len(_COMPILES) - start
