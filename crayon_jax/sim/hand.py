"""Floating Franka Panda hand: 6-DoF position-servoed base, two position-controlled fingers.

Frame convention (PROTOCOL.md §1): hand z = approach (fingers point along +z), y = finger axis,
x = y cross z. The base is a chain of three world-axis slide joints and three hinges composing
R = Ry(a) Rx(b) Rz(c) (intrinsic), so the servo targets are plain joint positions and both MJX and
native MuJoCo take the same control sequence. The chain is singular only when the approach axis
is parallel to world y, which a held (constant) orientation does not mind.

Visual geometry is the official Franka hand/finger mesh (``panda_assets``); collision uses cheap
primitive proxies (a palm capsule and a box per finger) because MJX cost grows with every contact
pair (reference/mjx_probe.md).
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import mujoco
import numpy as np

from crayon_jax.sim import panda_assets

# Unscaled Franka hand dimensions (m), read off the official meshes.
_FINGER_Z = 0.0584  # finger body origin on the hand z axis
_FINGER_LEN = 0.054  # finger length along z
_FINGER_HALF_X = 0.0105
_FINGER_HALF_Y = 0.0115
_PAD_HALF = 0.01  # half length of the distal finger pad
_FINGER_OPEN = 0.04  # max opening of one finger (slide joint range)
_PALM_Z = 0.03
_PALM_RADIUS = 0.03
_PALM_HALF_LEN = 0.07

HAND_JOINTS = ("hand_x", "hand_y", "hand_z", "hand_ry", "hand_rx", "hand_rz")
FINGER_JOINTS = ("finger_left", "finger_right")
HAND_BODIES = ("hand", "finger_left", "finger_right")


@dataclasses.dataclass(frozen=True)
class HandParams:
    """Servo and geometry parameters of the hand (defaults verified on the fixtures).

    Attributes:
      scale: uniform scale of the hand (protocol: 1.2).
      kp_pos, kv_pos: translational servo stiffness (N/m) and damping (N s/m).
      kp_rot, kv_rot: rotational servo stiffness (N m/rad) and damping.
      kp_finger, kv_finger: finger servo gains; finger_force: force limit per finger (N).
      force_limit, torque_limit: base actuator limits.
      hand_mass, finger_mass: kg (gravity compensated).
      friction: sliding friction of hand contact pairs.
      finger_proxy: ``box`` (default: flat pads, a reliable grip on handle bars) or
        ``capsule`` (cheaper in MJX, 2 contacts per pair instead of 4, but on the fixtures'
        bars the grip slipped in half the pull trials, measured 2026-12-13).
    """

    scale: float = 1.2
    kp_pos: float = 4000.0
    kv_pos: float = 200.0
    kp_rot: float = 300.0
    kv_rot: float = 20.0
    kp_finger: float = 2000.0
    kv_finger: float = 40.0
    finger_force: float = 70.0
    force_limit: float = 400.0
    torque_limit: float = 60.0
    hand_mass: float = 0.73
    finger_mass: float = 0.05
    friction: float = 1.2
    finger_proxy: str = "box"


def add_hand(spec: mujoco.MjSpec, params: HandParams) -> None:
    """Adds the floating hand (bodies, joints, actuators, visual meshes) to ``spec``.

    Collision proxies get ``contype = conaffinity = 0``: the scene adds explicit contact pairs.

    Args:
      spec: the scene spec to modify in place.
      params: hand parameters. (Suction mode needs no change here: the fingers are commanded
        closed and the scene adds the weld.)
    """
    s = params.scale
    mesh_dir = panda_assets.panda_mesh_dir()
    spec.add_mesh(name="panda_hand", file=str(mesh_dir / "hand.stl"), scale=[s, s, s])
    spec.add_mesh(name="panda_finger", file=str(mesh_dir / "finger.stl"), scale=[s, s, s])
    spec.add_material(name="panda_white", rgba=[0.95, 0.95, 0.95, 1.0])
    spec.add_material(name="panda_dark", rgba=[0.25, 0.25, 0.27, 1.0])

    hand = spec.worldbody.add_body(name="hand", gravcomp=1.0)
    hand.mass = params.hand_mass
    hand.inertia = [2e-3, 1e-3, 2e-3]
    hand.explicitinertial = True
    slide, hinge = mujoco.mjtJoint.mjJNT_SLIDE, mujoco.mjtJoint.mjJNT_HINGE
    axes = {"x": [1, 0, 0], "y": [0, 1, 0], "z": [0, 0, 1]}
    for name in HAND_JOINTS:
        kind = slide if name in ("hand_x", "hand_y", "hand_z") else hinge
        axis = axes[name[-1]]
        hand.add_joint(name=name, type=kind, axis=axis, armature=0.1 if kind == slide else 0.05,
                       limited=mujoco.mjtLimited.mjLIMITED_FALSE)
    hand.add_geom(name="hand_visual", type=mujoco.mjtGeom.mjGEOM_MESH, meshname="panda_hand",
                  material="panda_white", contype=0, conaffinity=0, group=1, mass=0.0)
    hand.add_geom(
        name="hand_palm", type=mujoco.mjtGeom.mjGEOM_CAPSULE,
        size=[_PALM_RADIUS * s, _PALM_HALF_LEN * s, 0], pos=[0, 0, _PALM_Z * s],
        quat=[np.cos(np.pi / 4), np.sin(np.pi / 4), 0, 0],  # capsule axis along hand y
        contype=0, conaffinity=0, group=3, mass=0.0, rgba=[0.2, 0.6, 0.9, 0.3],
    )
    tip = (_FINGER_Z + _FINGER_LEN) * s
    hand.add_site(name="tcp", pos=[0, 0, tip - _PAD_HALF * s], size=[0.005, 0, 0], group=4)
    hand.add_site(name="tip", pos=[0, 0, tip], size=[0.005, 0, 0], group=4)

    for side, quat in (("left", [1, 0, 0, 0]), ("right", [0, 0, 0, 1])):
        finger = hand.add_body(name=f"finger_{side}", pos=[0, 0, _FINGER_Z * s], quat=quat,
                               gravcomp=1.0)
        finger.mass = params.finger_mass
        finger.inertia = [1e-5, 1e-5, 1e-5]
        finger.explicitinertial = True
        finger.add_joint(name=f"finger_{side}", type=slide, axis=[0, 1, 0], armature=0.1,
                         range=[0, _FINGER_OPEN * s], limited=mujoco.mjtLimited.mjLIMITED_TRUE)
        finger.add_geom(name=f"finger_{side}_visual", type=mujoco.mjtGeom.mjGEOM_MESH,
                        meshname="panda_finger", material="panda_dark", contype=0,
                        conaffinity=0, group=1, mass=0.0)
        if params.finger_proxy == "box":
            size = [_FINGER_HALF_X * s, _FINGER_HALF_Y * s, _FINGER_LEN / 2 * s]
            pad = dict(type=mujoco.mjtGeom.mjGEOM_BOX, size=size,
                       pos=[0, _FINGER_HALF_Y * s, _FINGER_LEN / 2 * s])
        elif params.finger_proxy == "capsule":
            r = _FINGER_HALF_Y * s  # inner surface at finger y = 0, like the real finger
            pad = dict(type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[r, _FINGER_LEN / 2 * s - r, 0],
                       pos=[0, r, _FINGER_LEN / 2 * s])
        else:
            raise ValueError(f"finger_proxy must be 'box' or 'capsule', got "
                             f"{params.finger_proxy!r}")
        finger.add_geom(name=f"finger_{side}_pad", contype=0, conaffinity=0, group=3, mass=0.0,
                        rgba=[0.9, 0.4, 0.2, 0.3], **pad)

    limits = {"hand_x": params.force_limit, "hand_ry": params.torque_limit}
    for name in HAND_JOINTS:
        is_slide = name in ("hand_x", "hand_y", "hand_z")
        act = spec.add_actuator(name=f"act_{name}", target=name,
                                trntype=mujoco.mjtTrn.mjTRN_JOINT)
        if is_slide:
            act.set_to_position(kp=params.kp_pos, kv=params.kv_pos)
        else:
            act.set_to_position(kp=params.kp_rot, kv=params.kv_rot)
        lim = limits["hand_x"] if is_slide else limits["hand_ry"]
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-lim, lim]
    for name in FINGER_JOINTS:
        act = spec.add_actuator(name=f"act_{name}", target=name,
                                trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=params.kp_finger, kv=params.kv_finger)
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-params.finger_force, params.finger_force]


HAND_COLLISION_GEOMS = ("hand_palm", "finger_left_pad", "finger_right_pad")
FINGER_COLLISION_GEOMS = ("finger_left_pad", "finger_right_pad")


def finger_open_width(params: HandParams) -> float:
    """Per-finger opening (slide joint upper limit) in metres."""
    return _FINGER_OPEN * params.scale


def euler_from_rot(rot):
    """Hand hinge angles (a, b, c) with R = Ry(a) Rx(b) Rz(c).

    Args:
      rot: rotation ``[..., 3, 3]`` (columns = hand x, y, z in world).

    Returns:
      angles ``[..., 3]`` (rad). At the singularity (b = +-pi/2) c is set to 0.
    """
    b = jnp.arcsin(jnp.clip(-rot[..., 1, 2], -1.0, 1.0))
    a = jnp.arctan2(rot[..., 0, 2], rot[..., 2, 2])
    c = jnp.arctan2(rot[..., 1, 0], rot[..., 1, 1])
    return jnp.stack([a, b, c], axis=-1)


def rot_from_euler(angles):
    """Inverse of ``euler_from_rot``: ``[..., 3]`` -> ``[..., 3, 3]``."""
    a, b, c = angles[..., 0], angles[..., 1], angles[..., 2]
    ca, sa, cb, sb, cc, sc = jnp.cos(a), jnp.sin(a), jnp.cos(b), jnp.sin(b), jnp.cos(c), jnp.sin(c)
    o, z = jnp.ones_like(a), jnp.zeros_like(a)
    ry = jnp.stack([jnp.stack([ca, z, sa], -1), jnp.stack([z, o, z], -1),
                    jnp.stack([-sa, z, ca], -1)], -2)
    rx = jnp.stack([jnp.stack([o, z, z], -1), jnp.stack([z, cb, -sb], -1),
                    jnp.stack([z, sb, cb], -1)], -2)
    rz = jnp.stack([jnp.stack([cc, -sc, z], -1), jnp.stack([sc, cc, z], -1),
                    jnp.stack([z, z, o], -1)], -2)
    return ry @ rx @ rz
