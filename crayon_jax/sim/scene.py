"""Scene assembly: object spec (scaled) + floating hand + explicit contact pairs -> Scene."""

from __future__ import annotations

import dataclasses
import functools

import jax
import mujoco
import numpy as np
from mujoco import mjx

from crayon_jax.sim import hand as hand_lib
from crayon_jax.sim import mjx_patch
from crayon_jax.sim.config import SimConfig

# Weld eq_data: [anchor on body2 (3), anchor on body1 (3), relative quat (4), torquescale, 1];
# the real anchors and relative pose are written at activation time (rollout / native).
_WELD_DATA0 = np.array([0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 1, 1], dtype=np.float64)
# Contact sensor: data bits 1 << mjCONDATA_FOUND | 1 << mjCONDATA_DIST ("found dist"), reduce 1
# = mindist.
_CONTACT_DATA = (1 << int(mujoco.mjtConDataField.mjCONDATA_FOUND)) | (
    1 << int(mujoco.mjtConDataField.mjCONDATA_DIST))
_REDUCE_MINDIST = 1
_MOVABLE = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))


def scale_spec(spec: mujoco.MjSpec, s: float) -> None:
    """Uniformly scales an object spec in place (positions, sizes, meshes, slide ranges, mass).

    Masses from densities scale by s^3 automatically; explicit inertials are scaled by s^3
    (mass) and s^5 (inertia).

    Args:
      spec: object spec (no hand yet).
      s: scale factor > 0.
    """
    if not s > 0:
        raise ValueError(f"object scale must be > 0, got {s}")
    for body in spec.bodies:
        body.pos = np.asarray(body.pos) * s
        if body.explicitinertial:
            body.ipos = np.asarray(body.ipos) * s
            body.mass = body.mass * s**3
            body.inertia = np.asarray(body.inertia) * s**5
    for geom in spec.geoms:
        geom.pos = np.asarray(geom.pos) * s
        size = np.asarray(geom.size, dtype=float)
        if geom.type == mujoco.mjtGeom.mjGEOM_SPHERE:
            size[0] *= s
        elif geom.type in (mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_CYLINDER):
            size[:2] *= s
        elif geom.type != mujoco.mjtGeom.mjGEOM_MESH:
            size *= s
        geom.size = size
    for site in spec.sites:
        site.pos = np.asarray(site.pos) * s
        site.size = np.asarray(site.size) * s
    for joint in spec.joints:
        joint.pos = np.asarray(joint.pos) * s
        if joint.type == mujoco.mjtJoint.mjJNT_SLIDE:
            joint.range = np.asarray(joint.range) * s
    for mesh in spec.meshes:
        mesh.scale = np.asarray(mesh.scale) * s


@dataclasses.dataclass(frozen=True, eq=False)
class Scene:
    """A compiled scene: one object at one scale, one target joint, the hand (static data).

    Attributes:
      name: label, e.g. ``cabinet/drawer_slide@1.00``.
      mj_model: compiled MuJoCo model; ``mjx_model`` (a property, built on first use): the
        same on the device.
      scale: object scale s; suction: suction mode.
      target_joint: name; target_qadr / target_dadr: its qpos / dof address; target_body: id of
        its child body; target_range ``[2]``; target_type: ``hinge`` or ``slide``.
      target_bodies ``[k]``: the child body and its descendants (PartNet joints often move a
        geometry-free helper link whose child carries the part); a first contact on any of
        them counts as "on the target link".
      obj_qadr ``[n_obj_q]``: qpos addresses of the object's joints (the Trial.object_qpos order).
      obj_dadr ``[n_obj_q]``: their dof addresses.
      hand_qadr ``[6]``, finger_qadr ``[2]``: hand base and finger qpos addresses.
      hand_act ``[6]``, finger_act ``[2]``: actuator ids.
      hand_body: id of the hand body.
      geom_is_hand ``[ngeom]`` bool; geom_body ``[ngeom]``: body id of each geom.
      weld_body ``[n_weld]``: object body of each suction weld (eq ids 0..n_weld-1).
      grasp_offset: d, hand origin to finger-pad centre along z (m), read from the model.
      tip_offset: hand origin to fingertips along z (m).
      finger_open: per-finger opening (m).
      n_pairs: number of explicit contact pairs.
      native_model: the same model plus one contact sensor per paired object body (hand
        subtree vs that body; data = found, min distance). Sensors do not change the physics;
        MJX cannot compile body-matching contact sensors, so it gets ``mj_model``. The native
        backend reads first contacts from these sensors out of ``mujoco.rollout``.
      sensor_body ``[n_sensor]``: object body id of each contact sensor.
      hull_repairs: one line per paired hull that the contact-pair budget repaired or merge
        it fell back from (``sim/hull_merge.py``); empty when every hull was fine.
    """

    name: str
    mj_model: mujoco.MjModel
    scale: float
    suction: bool
    target_joint: str
    target_qadr: int
    target_dadr: int
    target_body: int
    target_range: np.ndarray
    target_bodies: np.ndarray
    target_type: str
    obj_qadr: np.ndarray
    obj_dadr: np.ndarray
    hand_qadr: np.ndarray
    finger_qadr: np.ndarray
    hand_act: np.ndarray
    finger_act: np.ndarray
    hand_body: int
    geom_is_hand: np.ndarray
    geom_body: np.ndarray
    weld_body: np.ndarray
    grasp_offset: float
    tip_offset: float
    finger_open: float
    n_pairs: int
    native_model: mujoco.MjModel | None = None
    sensor_body: np.ndarray | None = None
    hull_repairs: tuple[str, ...] = ()

    @functools.cached_property
    def mjx_model(self) -> mjx.Model:
        """``mj_model`` on the device (hull face normals from ``mjx_patch.convex_mesh``),
        built on first use: the native backend never needs it, and ``put_model`` is a large
        part of a scene's build (device transfers, one small compile per new array shape).
        Concrete arrays even when first read inside a trace."""
        with jax.ensure_compile_time_eval():
            return mjx_patch.put_model(self.mj_model)

    @property
    def n_obj_q(self) -> int:
        """Number of object joint values in a Trial."""
        return int(self.obj_qadr.shape[0])

    def pair_hulls(self) -> dict[str, int]:
        """The contact-pair budget per paired object body: ``{body name: geoms paired}``.

        With ``n_pairs`` this is what MJX's per-step collision cost follows (every pair is
        evaluated every step).
        """
        m = self.mj_model
        out: dict[str, int] = {}
        obj = {int(b) if self.geom_is_hand[a] else int(a)
               for a, b in zip(m.pair_geom1, m.pair_geom2, strict=True)}
        for g in sorted(obj):
            b = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, int(m.geom_bodyid[g]))
            out[b] = out.get(b, 0) + 1
        return out

    def pair_report(self) -> dict:
        """The scene's contact-pair report: ``{"n_pairs", "hulls" (pair_hulls),
        "hull_repairs" (list of str)}``, plain JSON."""
        return dict(n_pairs=self.n_pairs, hulls=self.pair_hulls(),
                    hull_repairs=list(self.hull_repairs))

    def object_joint_names(self) -> list[str]:
        """Names of the object joints, in Trial.object_qpos order."""
        m = self.mj_model
        ids = [int(np.nonzero(m.jnt_qposadr == a)[0][0]) for a in self.obj_qadr]
        return [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, i) for i in ids]


def build_scene(
    object_spec: mujoco.MjSpec,
    target_joint: str,
    *,
    scale: float = 1.0,
    sim: SimConfig | None = None,
    hand: hand_lib.HandParams | None = None,
    suction: bool = False,
    collision_geoms: tuple[str, ...] | None = None,
    pair_bodies: tuple[str, ...] | None = None,
    palm_only_geoms: tuple[str, ...] = (),
    name: str | None = None,
) -> Scene:
    """Assembles object + hand into a compiled scene with explicit hand-object contact pairs.

    Object self-collision is off (joint limits do that job); the only contacts are the pairs
    hand collision proxies x object collision geoms, which keeps MJX compile and step cost low.

    Args:
      object_spec: the object's MjSpec at scale 1 (copied, not modified).
      target_joint: name of the movable joint the trials act on.
      scale: object scale s.
      sim: solver/timing settings.
      hand: hand parameters.
      suction: add one inactive weld per paired object body (activated at first contact).
      collision_geoms: object geoms to pair with the hand (default: all geoms in group 3, or
        all object geoms if none is in group 3).
      pair_bodies: restrict pairs to these object bodies (default: all).
      palm_only_geoms: further object geoms paired with the palm proxy only (cheap
        capsule-box pairs for surroundings the fingers are unlikely to touch).
      name: scene label.

    Returns:
      Scene.

    Raises:
      KeyError: ``target_joint`` is not a movable joint of the object; the message lists them.
      ValueError: no collision geoms to pair.
    """
    sim = sim or SimConfig()
    hand = hand or hand_lib.HandParams()
    spec = object_spec.copy()
    movable = [j.name for j in spec.joints if j.type in _MOVABLE]
    if target_joint not in movable:
        raise KeyError(
            f"Unknown target joint {target_joint!r} for object {spec.modelname!r}; movable "
            f"joints: {movable}"
        )
    scale_spec(spec, scale)
    obj_geoms = [g for g in spec.geoms]
    if collision_geoms is None:
        col = [g.name for g in obj_geoms if g.group == 3]
        collision_geoms = tuple(col or [g.name for g in obj_geoms])
    if pair_bodies is not None:
        keep = set(pair_bodies)
        collision_geoms = tuple(
            g.name for g in obj_geoms if g.name in collision_geoms and g.parent.name in keep
        )
    if not collision_geoms:
        raise ValueError(f"object {spec.modelname!r} has no collision geoms to pair with the hand")

    spec.option.timestep = sim.timestep
    spec.option.iterations = sim.iterations
    spec.option.ls_iterations = sim.ls_iterations
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_PYRAMIDAL
    # Lighting of the SAPIEN base (reference/maniplm_protocol.md §1): ambient 0.5, a
    # directional light along (0, 1, -1) of 0.5 and white point lights at (1, 2, 2),
    # (1, -2, 2), (-1, 0, 1); the renderer jitters them slightly.
    spec.visual.headlight.ambient = [0.5] * 3
    spec.visual.headlight.diffuse = [0.0] * 3
    spec.visual.headlight.specular = [0.0] * 3
    spec.worldbody.add_light(name="sun", type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
                             pos=[0, -2, 3], dir=[0, 1, -1], diffuse=[0.5] * 3, castshadow=False)
    for i, pos in enumerate(([1, 2, 2], [1, -2, 2], [-1, 0, 1])):
        spec.worldbody.add_light(name=f"point{i}", type=mujoco.mjtLightType.mjLIGHT_POINT,
                                 pos=pos, diffuse=[0.5] * 3, castshadow=False)
    spec.worldbody.add_camera(name="protocol", pos=[-5, 0, 2], fovy=35.0)
    hand_lib.add_hand(spec, hand)
    mu = hand.friction
    friction = [mu, mu, 0.005, 1e-4, 1e-4]
    for hg in hand_lib.HAND_COLLISION_GEOMS:
        for og in collision_geoms:
            spec.add_pair(geomname1=hg, geomname2=og, condim=3, friction=friction)
    for og in palm_only_geoms:
        if og not in collision_geoms:
            spec.add_pair(geomname1="hand_palm", geomname2=og, condim=3, friction=friction)
    weld_bodies: list[str] = []
    if suction:
        bodies = {spec.geom(g).parent.name for g in collision_geoms}
        for b in sorted(bodies):
            spec.add_equality(type=mujoco.mjtEq.mjEQ_WELD, name1="hand", name2=b,
                              objtype=mujoco.mjtObj.mjOBJ_BODY, active=False,
                              data=_WELD_DATA0)
            weld_bodies.append(b)
    m = spec.compile()
    scene = _index_scene(m, spec, target_joint, scale, suction, weld_bodies,
                         name or f"{spec.modelname}/{target_joint}@{scale:.2f}", hand)
    paired = sorted({spec.geom(g).parent.name for g in (*collision_geoms, *palm_only_geoms)})
    for b in paired:
        spec.add_sensor(name=f"contact_{b}", type=mujoco.mjtSensor.mjSENS_CONTACT,
                        objtype=mujoco.mjtObj.mjOBJ_XBODY, objname="hand",
                        reftype=mujoco.mjtObj.mjOBJ_BODY, refname=b,
                        intprm=[_CONTACT_DATA, _REDUCE_MINDIST, 1])
    native = spec.compile()
    body_ids = [mujoco.mj_name2id(native, mujoco.mjtObj.mjOBJ_BODY, b) for b in paired]
    return dataclasses.replace(scene, native_model=native,
                               sensor_body=np.array(body_ids, dtype=np.int32))


def _subtree(m: mujoco.MjModel, root: int) -> np.ndarray:
    """Body ids of ``root`` and all its descendants."""
    ids = [root]
    for b in range(root + 1, m.nbody):
        if m.body_parentid[b] in ids:
            ids.append(b)
    return np.array(ids, dtype=np.int32)


def _index_scene(m, spec, target_joint, scale, suction, weld_bodies, name, hand) -> Scene:
    jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, target_joint)
    hand_names = set(hand_lib.HAND_JOINTS) | set(hand_lib.FINGER_JOINTS)
    obj_j = [j for j in range(m.njnt) if m.jnt_type[j] in _MOVABLE
             and mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j) not in hand_names]

    def qadr(names):
        return np.array([m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)]
                         for n in names], dtype=np.int32)

    def act(names):
        return np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, f"act_{n}")
                         for n in names], dtype=np.int32)

    hand_bodies = {mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, b) for b in hand_lib.HAND_BODIES}
    geom_is_hand = np.array([m.geom_bodyid[g] in hand_bodies for g in range(m.ngeom)])
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    hid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "hand")
    site = lambda n: m.site_pos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, n)]  # noqa: E731
    return Scene(
        name=name,
        mj_model=m,
        scale=float(scale),
        suction=suction,
        target_joint=target_joint,
        target_qadr=int(m.jnt_qposadr[jid]),
        target_dadr=int(m.jnt_dofadr[jid]),
        target_body=int(m.jnt_bodyid[jid]),
        target_range=np.array(m.jnt_range[jid], dtype=np.float64),
        target_bodies=_subtree(m, int(m.jnt_bodyid[jid])),
        target_type="slide" if m.jnt_type[jid] == mujoco.mjtJoint.mjJNT_SLIDE else "hinge",
        obj_qadr=np.array([m.jnt_qposadr[j] for j in obj_j], dtype=np.int32),
        obj_dadr=np.array([m.jnt_dofadr[j] for j in obj_j], dtype=np.int32),
        hand_qadr=qadr(hand_lib.HAND_JOINTS),
        finger_qadr=qadr(hand_lib.FINGER_JOINTS),
        hand_act=act(hand_lib.HAND_JOINTS),
        finger_act=act(hand_lib.FINGER_JOINTS),
        hand_body=hid,
        geom_is_hand=geom_is_hand,
        geom_body=np.array(m.geom_bodyid, dtype=np.int32),
        weld_body=np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, b)
                            for b in weld_bodies], dtype=np.int32),
        grasp_offset=float(site("tcp")[2]),
        tip_offset=float(site("tip")[2]),
        finger_open=hand_lib.finger_open_width(hand),
        n_pairs=int(m.npair),
    )
