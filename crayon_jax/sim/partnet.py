"""Converted PartNet-Mobility objects (``mjcf_assets/``) as scenes, with surface-sampled GT trials.

Reads only the converter's output files (manifest records and ``object.xml``), never the
``assets/`` code. The contact-pair budget follows reference/mjx_probe.md: the target link's
hulls are paired with every hand proxy, the parent link's hulls with the palm only, each merged
down to ``SimConfig.max_link_hulls`` / ``max_parent_hulls`` hulls (``sim/hull_merge.py``).
"""

from __future__ import annotations

import dataclasses
import functools
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from crayon_jax import geometry
from crayon_jax.sim.config import SimConfig
from crayon_jax.sim.hull_merge import merge_link_hulls
from crayon_jax.sim.samplers import (
    draw_object_qpos,
    joint_id,
    kinematics,
    qpos_bounds,
    sample_object_qpos,
    task_signs,
)
from crayon_jax.sim.scene import Scene, build_scene
from crayon_jax.types import Camera, Pose, Trial


@dataclasses.dataclass(frozen=True)
class ObjectAsset:
    """One converted object: its manifest record and the path of its MJCF."""

    object_id: str
    category: str
    record: dict
    xml_path: Path

    def spec(self) -> mujoco.MjSpec:
        """A fresh MjSpec of the object at scale 1."""
        return mujoco.MjSpec.from_file(str(self.xml_path))

    @property
    def joints(self) -> list[dict]:
        """Movable joints of the manifest record."""
        return self.record["joints"]


def load_asset(assets_root: str | Path, object_id: str) -> ObjectAsset:
    """Loads one converted object's record.

    Raises:
      FileNotFoundError: no record (run the converter, ``crayon-convert``, first).
      ValueError: the object was skipped or failed its stability check (the reason is quoted).
    """
    root = Path(assets_root)
    rec_path = root / str(object_id) / "record.json"
    if not rec_path.is_file():
        raise FileNotFoundError(f"no converted object {object_id!r} under {root} "
                                f"({rec_path} missing); run crayon-convert on the dataset first")
    rec = json.loads(rec_path.read_text())
    if rec.get("status") != "ok":
        raise ValueError(f"object {object_id} has status {rec.get('status')!r}: "
                         f"{rec.get('skip_reason') or rec.get('stability')}")
    return ObjectAsset(str(object_id), rec.get("category", ""), rec, root / rec["xml_path"])


def list_assets(assets_root: str | Path) -> list[str]:
    """Ids of converted objects with status ``ok``, sorted."""
    out = []
    for rec_path in sorted(Path(assets_root).glob("*/record.json")):
        rec = json.loads(rec_path.read_text())
        if rec.get("status") == "ok":
            out.append(rec["id"])
    return out


def object_scene(asset: ObjectAsset, joint: str, **kwargs) -> Scene:
    """Scene for one movable joint of a converted object (pair budget in the module doc).

    Args:
      asset: the converted object.
      joint: movable joint name (URDF name).
      **kwargs: ``scale``, ``sim``, ``hand``, ``suction`` for ``build_scene``.

    Returns:
      Scene; its ``hull_repairs`` list the hulls the budget repaired or fell back from.

    Raises:
      KeyError: no such movable joint.
      SceneError: the scene could not be built; the message names object, joint and (for a
        hull that no repair saves) the body and hull.
    """
    info = {j["name"]: j for j in asset.joints}
    if joint not in info:
        raise KeyError(f"object {asset.object_id} has no movable joint {joint!r}; movable "
                       f"joints: {sorted(info)}")
    try:
        spec = asset.spec()
        child, parent = info[joint]["child_link"], info[joint]["parent_link"]
        moving = _subtree_names(spec, child)
        link = tuple(g.name for g in spec.geoms if g.group == 3 and g.parent.name in moving)
        around = tuple(g.name for g in spec.geoms if g.group == 3 and g.parent.name == parent)
        if not link:
            raise ValueError(f"link {child!r} has no collision hulls")
        sim = kwargs.get("sim") or SimConfig()
        link = merge_link_hulls(spec, link, sim.max_link_hulls, "linkhull")
        around = merge_link_hulls(spec, around, sim.max_parent_hulls, "parenthull")
        scene = build_scene(spec, joint, collision_geoms=link.geoms,
                            palm_only_geoms=around.geoms,
                            name=f"{asset.object_id}/{joint}@{kwargs.get('scale', 1.0):.2f}",
                            **kwargs)
    except Exception as e:  # noqa: BLE001 - re-raised with the object and joint named
        raise SceneError(f"object {asset.object_id} ({asset.category}) joint {joint!r}: "
                         f"{type(e).__name__}: {e}") from e
    return dataclasses.replace(scene, hull_repairs=link.repairs + around.repairs)


class SceneError(ValueError):
    """An object scene could not be built; the message names object, joint and hull."""


def check_mjx(xml_path: str | Path, record: dict) -> dict:
    """The converter's MJX check: builds each movable joint's scene at the default budget.

    Every scene (hand included, ``SimConfig()``'s contact-pair budget, grasp mode) goes
    through ``object_scene``, so MJX's mesh preprocessing (``mjx_patch.put_model``) sees every
    paired hull, merged ones included; a RuntimeWarning there (a NaN face normal) is a failure.
    Module level and picklable: ``assets.convert`` runs it in its worker processes.

    Args:
      xml_path: the converted ``object.xml``; record: its record (``id``, ``category``,
        ``joints``).

    Returns:
      ``{"ok": bool, "joints": {name: {"ok", "reason", "n_pairs", "hull_repairs"}}}``; a
      reason names object, joint and (where one is at fault) the hull.
    """
    import warnings

    asset = ObjectAsset(str(record["id"]), record.get("category", ""), record, Path(xml_path))
    out = {}
    for j in asset.joints:
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                sc = object_scene(asset, j["name"])
            bad = [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]
            out[j["name"]] = dict(
                ok=not bad, n_pairs=sc.n_pairs, hull_repairs=list(sc.hull_repairs),
                reason=(f"object {asset.object_id} joint {j['name']!r}: MJX warned {bad[0]!r}"
                        if bad else None))
        except Exception as e:  # noqa: BLE001 - the check reports, the converter decides
            out[j["name"]] = dict(ok=False, n_pairs=None, hull_repairs=[],
                                  reason=f"{type(e).__name__}: {e}")
    return dict(ok=all(r["ok"] for r in out.values()), joints=out)


def _subtree_names(spec: mujoco.MjSpec, root: str) -> set[str]:
    """Names of body ``root`` and its descendants (helper links carry no geometry)."""
    names, stack = set(), [spec.body(root)]
    while stack:
        b = stack.pop()
        names.add(b.name)
        stack.extend(b.bodies)
    return names


@dataclasses.dataclass(frozen=True)
class SurfaceSamples:
    """Points on the target link's collision surface, in the link frame of the scene.

    Attributes:
      points ``[K, 3]``, normals ``[K, 3]`` (outward).
    """

    points: np.ndarray
    normals: np.ndarray


def link_surface_samples(scene: Scene, n: int = 2048, seed: int = 0) -> SurfaceSamples:
    """Area-weighted samples on the target link's paired hulls (host, once per scene)."""
    m = scene.mj_model
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    b = scene.target_body
    tris, nrm = [], []
    for g in range(m.ngeom):
        if (m.geom_bodyid[g] not in scene.target_bodies or m.geom_group[g] != 3
                or m.geom_type[g] != 7):
            continue
        mid = m.geom_dataid[g]
        va, vn = m.mesh_vertadr[mid], m.mesh_vertnum[mid]
        fa, fn = m.mesh_faceadr[mid], m.mesh_facenum[mid]
        v = m.mesh_vert[va:va + vn] @ d.geom_xmat[g].reshape(3, 3).T + d.geom_xpos[g]
        f = m.mesh_face[fa:fa + fn]
        t = v[f]
        tris.append(t)
        centre = v.mean(axis=0)
        fnorm = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
        # orient outward from the hull centre (hull faces are convex)
        flip = np.sign(np.sum(fnorm * (t.mean(axis=1) - centre), axis=1, keepdims=True))
        nrm.append(fnorm * np.where(flip == 0, 1.0, flip))
    if not tris:
        raise ValueError(f"scene {scene.name}: target link has no mesh hulls to sample")
    tris, nrm = np.concatenate(tris), np.concatenate(nrm)
    area = np.linalg.norm(nrm, axis=1) / 2
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(tris), size=n, p=area / area.sum())
    u, v = rng.random((2, n))
    swap = u + v > 1
    u, v = np.where(swap, 1 - u, u), np.where(swap, 1 - v, v)
    t = tris[idx]
    pts = t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])
    normals = nrm[idx] / np.linalg.norm(nrm[idx], axis=1, keepdims=True)
    rot, pos = d.xmat[b].reshape(3, 3), d.xpos[b]
    return SurfaceSamples(points=(pts - pos) @ rot, normals=normals @ rot)


def surface_trial(key: jax.Array, scene: Scene, samples: SurfaceSamples, task_sign: float,
                  approach_noise: float = 0.05, qpos: jax.Array | None = None) -> Trial:
    """GT trial on a converted object (PROTOCOL.md §4): a surface point facing the camera.

    z = -normal + U(-0.05, 0.05)^3 (normalised), y random perpendicular to z, M from the joint
    kinematics. Visibility is approximated by "normal faces the camera" (no occlusion test; the
    render-mask sampler of the dataset issue replaces it). Traces the scene (one program per
    scene); ``surface_trials`` is the batched form that compiles once per batch size.

    Args:
      qpos: initial object joint values ``[n_obj_q]`` (default: sampled here, unsettled; see
        ``surface_trials`` for settled states).
    """
    task_sign = jnp.asarray(task_sign, jnp.float32)
    if qpos is None:  # the first of surface_pose's 5 keys, which it leaves for the state
        qpos = sample_object_qpos(jax.random.split(key, 5)[0], scene, task_sign)
    d = kinematics(scene, qpos)
    b, jid = scene.target_body, joint_id(scene, scene.target_qadr)
    frames = LinkFrames(pos=d.xpos[b], rot=d.xmat[b], axis=d.xaxis[jid], anchor=d.xanchor[jid])
    pose, cam = surface_pose(key, frames, jnp.asarray(samples.points),
                             jnp.asarray(samples.normals), scene.target_type == "slide",
                             scene.scale, task_sign, approach_noise)
    return Trial(object_qpos=qpos, pose=pose, task_sign=task_sign, camera=cam,
                 valid=jnp.array(True))


@struct.dataclass
class LinkFrames:
    """The target link's pose and joint frame at one object state (world frame).

    Attributes:
      pos ``[3]``, rot ``[3, 3]``: target body position and rotation; axis ``[3]``, anchor
      ``[3]``: target joint axis and anchor (MuJoCo ``xaxis`` / ``xanchor``).
    """

    pos: jax.Array
    rot: jax.Array
    axis: jax.Array
    anchor: jax.Array


def surface_pose(key: jax.Array, frames: LinkFrames, points: jax.Array, normals: jax.Array,
                 slide, scale, task_sign, approach_noise: float = 0.05
                 ) -> tuple[Pose, Camera]:
    """The pure core of ``surface_trial``: no scene, so one program serves every scene.

    Args:
      key: PRNG key (split 5 ways as ``surface_trial`` always has); frames: ``LinkFrames``;
      points, normals ``[K, 3]``: ``SurfaceSamples`` (link frame); slide: bool (may be traced);
      scale: object scale; task_sign ``[]``.

    Returns:
      (GT Pose, protocol Camera), unbatched.
    """
    _, ks, kz, ky, kcam = jax.random.split(key, 5)
    pts = frames.pos + points @ frames.rot.T
    nrm = normals @ frames.rot.T
    cam = geometry.sample_camera(kcam, scale)
    eye = cam.world_from_cam[:3, 3]
    facing = jnp.sum(nrm * (eye - pts), axis=1) > 0
    p = jnp.where(facing, 1.0, 1e-6)
    i = jax.random.choice(ks, pts.shape[0], p=p / p.sum())
    contact, normal = pts[i], nrm[i]
    z = geometry.approach_axis(normal, jax.random.uniform(kz, (3,), minval=-approach_noise,
                                                          maxval=approach_noise))
    y = geometry.perpendicular(jax.random.normal(ky, (3,)), z)
    mdir = geometry.move_direction(frames.axis, frames.anchor, contact, slide, task_sign)
    return Pose(contact=contact, up=z, forward=y, move_dir=mdir), cam


# Module level, so every scene (and every call) shares them, never one per scene (STYLE.md
# §7.2): the pose sampler compiles once per (batch size, surface samples), the joint-state
# draw (a few ops) once per (batch size, object joints).
_draw_qpos_batch = jax.jit(jax.vmap(draw_object_qpos, in_axes=(0, 0, None, None, None, None)))


@functools.partial(jax.jit, static_argnames=("approach_noise",))
def _surface_batch(keys, frames, points, normals, slide, scale, signs,
                   approach_noise: float = 0.05) -> tuple[Pose, Camera]:
    return jax.vmap(surface_pose, in_axes=(0, 0, None, None, None, None, 0, None))(
        keys, frames, points, normals, slide, scale, signs, approach_noise)


def link_frames(scene: Scene, object_qpos: np.ndarray) -> LinkFrames:
    """Host MuJoCo kinematics of the target link and joint at object states ``[B, n_obj_q]``.

    Returns:
      LinkFrames with leading axis ``[B]`` (float32 jax arrays).
    """
    m = scene.mj_model
    d = mujoco.MjData(m)
    b, jid = scene.target_body, joint_id(scene, scene.target_qadr)
    q = np.asarray(object_qpos, np.float64)
    out = {k: np.zeros((len(q),) + s) for k, s in
           (("pos", (3,)), ("rot", (3, 3)), ("axis", (3,)), ("anchor", (3,)))}
    for i in range(len(q)):
        d.qpos[:] = m.qpos0
        d.qpos[scene.obj_qadr] = q[i]
        mujoco.mj_kinematics(m, d)
        out["pos"][i], out["rot"][i] = d.xpos[b], d.xmat[b].reshape(3, 3)
        out["axis"][i], out["anchor"][i] = d.xaxis[jid], d.xanchor[jid]
    return LinkFrames(**{k: jnp.asarray(v, jnp.float32) for k, v in out.items()})


def surface_trials(key: jax.Array, scene: Scene, samples: SurfaceSamples, n: int,
                   task: str = "mixed", settle_steps: int = 250,
                   approach_noise: float = 0.05) -> Trial:
    """``n`` GT trials whose object states were settled first (``native.settle_object_qpos``).

    Compiles once per batch size (and sample count) for the whole process, not per scene: the
    scene enters the jitted samplers only as arrays (joint limits, link frames from host
    kinematics, samples, scale).

    Returns:
      Trial with leading axis ``[n]``.
    """
    from crayon_jax.sim.native import settle_object_qpos

    signs = task_signs(task, n)
    kq, kt = jax.random.split(key)
    lo, ti, lo_t, span = qpos_bounds(scene)
    q = _draw_qpos_batch(jax.random.split(kq, n), signs, jnp.asarray(lo, jnp.float32),
                         jnp.asarray(ti, jnp.int32), jnp.float32(lo_t), jnp.float32(span))
    if settle_steps:
        q, _ = settle_object_qpos(scene, np.asarray(q), steps=settle_steps)
    return surface_trials_at(kt, scene, samples, np.asarray(q, np.float32), signs,
                             approach_noise)


def surface_trials_at(key: jax.Array, scene: Scene, samples: SurfaceSamples,
                      object_qpos: np.ndarray, signs: jax.Array,
                      approach_noise: float = 0.05) -> Trial:
    """GT trials at given object states: one surface-sampled pose (and camera) per state.

    Args:
      key: PRNG key; scene, samples: as ``surface_trials``.
      object_qpos: object joint values ``[B, n_obj_q]``; signs: task signs ``[B]``.

    Returns:
      Trial ``[B]`` (M in each trial's sign at its state).
    """
    q = np.asarray(object_qpos, np.float32)
    n = q.shape[0]
    signs = jnp.asarray(signs, jnp.float32)
    pose, cam = _surface_batch(jax.random.split(key, n), link_frames(scene, q),
                               jnp.asarray(samples.points, jnp.float32),
                               jnp.asarray(samples.normals, jnp.float32),
                               jnp.asarray(scene.target_type == "slide"),
                               jnp.float32(scene.scale), signs, approach_noise=approach_noise)
    return Trial(object_qpos=jnp.asarray(q), pose=pose, task_sign=signs, camera=cam,
                 valid=jnp.ones(n, bool))
