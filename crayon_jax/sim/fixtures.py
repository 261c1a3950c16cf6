"""Procedural articulated fixtures (project-made, no PartNet data), built with mujoco.MjSpec.

Both fixtures follow the PartNet conventions used for real objects: z up, base body ``base`` at
the origin, front facing -x, size about one metre. Every movable joint has a handle; its
``HandleInfo`` gives the ground-truth grasp (used by the ground-truth policy) in the link frame.
Joint properties follow PROTOCOL.md §1 (damping 10, friction 4).
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

_WOOD = (0.62, 0.45, 0.30, 1.0)
_PANEL = (0.80, 0.68, 0.52, 1.0)
_METAL = (0.55, 0.57, 0.60, 1.0)


@dataclasses.dataclass(frozen=True)
class HandleInfo:
    """Ground-truth grasp on a handle bar, in the child link's frame (scale 1).

    Attributes:
      joint: name of the movable joint the handle opens.
      geom: name of the handle bar geom.
      center: centre of the bar's grasp face ``[3]`` (point P at zero contact noise).
      normal: outward normal of that face ``[3]`` (approach z = -normal).
      bar_axis: unit direction along the bar ``[3]`` (fingers close across it).
      half_length: half length of the bar (contact noise is drawn along the bar).
      face: name of a flat face geom of the same link (used by the suction test), its centre and
        outward normal in ``face_center``/``face_normal``.
    """

    joint: str
    geom: str
    center: tuple[float, float, float]
    normal: tuple[float, float, float]
    bar_axis: tuple[float, float, float]
    half_length: float
    face: str
    face_center: tuple[float, float, float]
    face_normal: tuple[float, float, float]


@dataclasses.dataclass(frozen=True)
class Fixture:
    """A procedural object: its spec factory output plus ground-truth handle metadata."""

    name: str
    category: str
    spec: mujoco.MjSpec
    handles: dict[str, HandleInfo]
    collision_geoms: tuple[str, ...]
    reach: dict[str, tuple[tuple[str, ...], tuple[str, ...]]]

    def pair_geoms(self, joint: str, full: bool = False
                   ) -> tuple[tuple[str, ...], tuple[str, ...]]:
        """Contact-pair budget of a scene acting on ``joint``.

        Returns ``(link_geoms, surroundings)``: the target link's geoms are paired with every
        hand proxy, the carcass parts the hand can reach from the front with the palm only.
        MJX evaluates every pair at every step, so this budget sets its speed
        (reference/mjx_probe.md; BENCHMARKS.md). ``full=True`` pairs every collision geom with
        every proxy.
        """
        if joint not in self.reach:
            raise KeyError(f"fixture {self.name!r} has no joint {joint!r}; joints: "
                           f"{sorted(self.reach)}")
        if full:
            return self.collision_geoms, ()
        link, around = self.reach[joint]
        return (tuple(g for g in link if g in self.collision_geoms),
                tuple(g for g in around if g in self.collision_geoms))

    def make_scene(self, joint: str, *, full_pairs: bool = False, **kwargs):
        """Builds the compiled scene for ``joint`` with this fixture's pair budget.

        Args:
          joint: target joint name.
          full_pairs: pair every collision geom with every hand proxy (slower, full fidelity).
          **kwargs: passed to ``scene.build_scene`` (scale, sim, hand, suction, name).
        """
        from crayon_jax.sim.scene import build_scene

        link, around = self.pair_geoms(joint, full=full_pairs)
        return build_scene(self.spec, joint, collision_geoms=link, palm_only_geoms=around,
                           **kwargs)


def _box(body, name, center, half, rgba, collide, geoms, density=150.0):
    # Hollow-panel density (kg/m^3) keeps moving parts light (drawer ~2 kg), as real furniture.
    body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_BOX, pos=list(center), size=list(half),
                  rgba=list(rgba), contype=0, conaffinity=0, group=2, density=density)
    if collide:
        geoms.append(name)


def _set_joint_defaults(spec: mujoco.MjSpec, damping=10.0, frictionloss=4.0, armature=0.01):
    spec.compiler.degree = False  # ranges below are in radians
    spec.default.joint.damping = [damping, 0.0, 0.0]  # MuJoCo 4: [linear, 0, 0]
    spec.default.joint.frictionloss = frictionloss
    spec.default.joint.armature = armature


def _handle(body, prefix, bar_center, bar_half, post_offsets, post_dir, geoms):
    """A bar handle with two visual posts back to the panel (posts along -post_dir)."""
    _box(body, f"{prefix}_handle", bar_center, bar_half, _METAL, True, geoms)
    standoff = 0.05
    for k, off in enumerate(post_offsets):
        c = np.asarray(bar_center) + np.asarray(off) - np.asarray(post_dir) * standoff / 2
        half = np.where(np.abs(post_dir) > 0, standoff / 2, 0.006)
        _box(body, f"{prefix}_post{k}", c, half, _METAL, False, geoms)


def make_cabinet(handles: bool = True) -> Fixture:
    """Cabinet with a prismatic top drawer and a revolute bottom door (hinged on its -y edge).

    Args:
      handles: add handle bars (False gives flat fronts, for the suction test).

    Returns:
      Fixture named ``cabinet``; joints ``drawer_slide`` (slide, opens along -x, 0..0.35 m) and
      ``door_hinge`` (hinge about +z, opens outward, 0..pi/2).
    """
    spec = mujoco.MjSpec()
    spec.modelname = "cabinet"
    _set_joint_defaults(spec)
    geoms: list[str] = []
    base = spec.worldbody.add_body(name="base")
    t = 0.02
    _box(base, "top", (0, 0, 0.5 - t / 2), (0.3, 0.4, t / 2), _WOOD, True, geoms)
    _box(base, "bottom", (0, 0, -0.5 + t / 2), (0.3, 0.4, t / 2), _WOOD, True, geoms)
    _box(base, "left", (0, -0.4 + t / 2, 0), (0.3, t / 2, 0.5), _WOOD, True, geoms)
    _box(base, "right", (0, 0.4 - t / 2, 0), (0.3, t / 2, 0.5), _WOOD, True, geoms)
    _box(base, "back", (0.3 - t / 2, 0, 0), (t / 2, 0.4, 0.5), _WOOD, True, geoms)
    _box(base, "shelf", (0, 0, 0.1), (0.3, 0.4 - t, t / 2), _WOOD, True, geoms)

    # Drawer: front panel flush with the carcass front (x = -0.3), slides along -x.
    drawer = base.add_body(name="drawer", pos=[0, 0, 0.295])
    drawer.add_joint(name="drawer_slide", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[-1, 0, 0],
                     range=[0.0, 0.35])
    _box(drawer, "drawer_front", (-0.31, 0, 0), (0.01, 0.375, 0.17), _PANEL, True, geoms)
    _box(drawer, "drawer_tray", (-0.02, 0, -0.15), (0.28, 0.36, 0.01), _PANEL, False, geoms)
    _box(drawer, "drawer_back", (0.25, 0, -0.07), (0.01, 0.36, 0.08), _PANEL, False, geoms)
    _box(drawer, "drawer_side0", (-0.02, -0.355, -0.07), (0.28, 0.005, 0.08), _PANEL, False,
         geoms)
    _box(drawer, "drawer_side1", (-0.02, 0.355, -0.07), (0.28, 0.005, 0.08), _PANEL, False,
         geoms)
    hx = -0.32 - 0.05 - 0.01  # bar centre x: panel face -0.32, 5 cm standoff, 1 cm half depth
    if handles:
        _handle(drawer, "drawer", (hx, 0, 0), (0.01, 0.12, 0.01), [(0, -0.1, 0), (0, 0.1, 0)],
                (-1, 0, 0), geoms)
    drawer_info = HandleInfo(
        joint="drawer_slide", geom="drawer_handle", center=(hx - 0.01, 0.0, 0.0),
        normal=(-1.0, 0.0, 0.0), bar_axis=(0.0, 1.0, 0.0), half_length=0.12,
        face="drawer_front", face_center=(-0.32, -0.28, -0.05), face_normal=(-1.0, 0.0, 0.0),
    )

    # Door: hinge on the -y edge at the front, panel spans +y; +angle swings it out to -x.
    door = base.add_body(name="door", pos=[-0.31, -0.38, -0.19])
    door.add_joint(name="door_hinge", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 0, 1],
                   range=[0.0, np.pi / 2])
    _box(door, "door_panel", (0, 0.38, 0), (0.01, 0.375, 0.285), _PANEL, True, geoms)
    if handles:
        _handle(door, "door", (hx + 0.31, 0.68, 0), (0.01, 0.01, 0.12),
                [(0, 0, -0.1), (0, 0, 0.1)], (-1, 0, 0), geoms)
    door_info = HandleInfo(
        joint="door_hinge", geom="door_handle", center=(hx + 0.31 - 0.01, 0.68, 0.0),
        normal=(-1.0, 0.0, 0.0), bar_axis=(0.0, 0.0, 1.0), half_length=0.12,
        face="door_panel", face_center=(-0.01, 0.55, 0.1), face_normal=(-1.0, 0.0, 0.0),
    )
    infos = {"drawer_slide": drawer_info, "door_hinge": door_info}
    reach = {
        "drawer_slide": (("drawer_front", "drawer_handle"), ("top", "left", "right")),
        "door_hinge": (("door_panel", "door_handle"), ("left", "right", "bottom")),
    }
    return Fixture("cabinet", "StorageFurniture", spec, infos, tuple(geoms), reach)


def make_chest(handles: bool = True) -> Fixture:
    """Chest with a revolute lid hinged along its back (+x) top edge, handle on top at the front.

    Returns:
      Fixture named ``chest``; joint ``lid_hinge`` (hinge about +y, lifts the front, 0..1.7 rad).
    """
    spec = mujoco.MjSpec()
    spec.modelname = "chest"
    _set_joint_defaults(spec)
    geoms: list[str] = []
    base = spec.worldbody.add_body(name="base")
    t = 0.02
    h = 0.25
    _box(base, "floor", (0, 0, -h + t / 2), (0.3, 0.4, t / 2), _WOOD, True, geoms)
    _box(base, "wall_front", (-0.3 + t / 2, 0, 0), (t / 2, 0.4, h), _WOOD, True, geoms)
    _box(base, "wall_back", (0.3 - t / 2, 0, 0), (t / 2, 0.4, h), _WOOD, True, geoms)
    _box(base, "wall_left", (0, -0.4 + t / 2, 0), (0.3, t / 2, h), _WOOD, True, geoms)
    _box(base, "wall_right", (0, 0.4 - t / 2, 0), (0.3, t / 2, h), _WOOD, True, geoms)
    lid = base.add_body(name="lid", pos=[0.3, 0, h])
    lid.add_joint(name="lid_hinge", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 1, 0],
                  range=[0.0, 1.7])
    # A light lid (about 0.8 kg): its gravity torque stays below the joint friction (4 N m), so a
    # half-open lid settles instead of falling shut.
    _box(lid, "lid_panel", (-0.31, 0, 0.015), (0.32, 0.41, 0.015), _PANEL, True, geoms,
         density=50.0)
    hz = 0.03 + 0.05 + 0.01
    if handles:
        _handle(lid, "lid", (-0.52, 0, hz), (0.01, 0.12, 0.01), [(0, -0.1, 0), (0, 0.1, 0)],
                (0, 0, 1), geoms)
    lid_info = HandleInfo(
        joint="lid_hinge", geom="lid_handle", center=(-0.52, 0.0, hz + 0.01),
        normal=(0.0, 0.0, 1.0), bar_axis=(0.0, 1.0, 0.0), half_length=0.12,
        face="lid_panel", face_center=(-0.45, 0.2, 0.03), face_normal=(0.0, 0.0, 1.0),
    )
    reach = {"lid_hinge": (("lid_panel", "lid_handle"), ("wall_front", "wall_left", "wall_right"))}
    return Fixture("chest", "Box", spec, {"lid_hinge": lid_info}, tuple(geoms), reach)


FIXTURES = {"cabinet": make_cabinet, "chest": make_chest}


def make_fixture(name: str, handles: bool = True) -> Fixture:
    """Builds a fixture by name (``cabinet`` or ``chest``).

    Raises:
      KeyError: unknown name; the message lists the known ones.
    """
    if name not in FIXTURES:
        raise KeyError(f"Unknown fixture {name!r}; known fixtures: {sorted(FIXTURES)}")
    return FIXTURES[name](handles=handles)
