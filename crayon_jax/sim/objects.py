"""Converted PartNet-Mobility objects (``mjcf_assets/``) as scenes, with surface-sampled GT trials.

Reads only the converter's output files (manifest records and ``object.xml``), never the
``assets/`` code. The contact-pair budget follows reference/mjx_probe.md: the target link's
hulls are paired with every hand proxy, the parent link's hulls with the palm only, each merged
down to ``SimConfig.max_link_hulls`` / ``max_parent_hulls`` hulls (``sim/hull_budget.py``).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from crayon_jax import geometry
from crayon_jax.sim.config import SimConfig
from crayon_jax.sim.hull_budget import merge_link_hulls
from crayon_jax.sim.policies import (
    _kinematics,
    _random_perp,
    joint_move_dir,
    sample_object_qpos,
    task_signs,
)
from crayon_jax.sim.scene import Scene, build_scene
from crayon_jax.types import Pose, Trial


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
    through ``object_scene``, so MJX's mesh preprocessing (``mjx_hulls.put_model``) sees every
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
    render-mask sampler of the dataset issue replaces it).

    Args:
      qpos: initial object joint values ``[n_obj_q]`` (default: sampled here, unsettled; see
        ``surface_trials`` for settled states).
    """
    kq, ks, kz, ky, kcam = jax.random.split(key, 5)
    task_sign = jnp.asarray(task_sign, jnp.float32)
    if qpos is None:
        qpos = sample_object_qpos(kq, scene, task_sign)
    d = _kinematics(scene, qpos)
    b = scene.target_body
    rot, pos = d.xmat[b], d.xpos[b]
    pts = pos + jnp.asarray(samples.points) @ rot.T
    nrm = jnp.asarray(samples.normals) @ rot.T
    cam = geometry.sample_camera(kcam, scene.scale)
    eye = cam.world_from_cam[:3, 3]
    facing = jnp.sum(nrm * (eye - pts), axis=1) > 0
    p = jnp.where(facing, 1.0, 1e-6)
    i = jax.random.choice(ks, pts.shape[0], p=p / p.sum())
    contact, normal = pts[i], nrm[i]
    z = geometry.normalize(-normal + jax.random.uniform(kz, (3,), minval=-approach_noise,
                                                        maxval=approach_noise))
    y = _random_perp(ky, z)
    mdir = joint_move_dir(scene, d, contact, task_sign)
    return Trial(object_qpos=qpos, pose=Pose(contact=contact, up=z, forward=y, move_dir=mdir),
                 task_sign=task_sign, camera=cam, valid=jnp.array(True))


def surface_trials(key: jax.Array, scene: Scene, samples: SurfaceSamples, n: int,
                   task: str = "mixed", settle_steps: int = 250) -> Trial:
    """``n`` GT trials whose object states were settled first (``native.settle_object_qpos``).

    Returns:
      Trial with leading axis ``[n]``.
    """
    from crayon_jax.sim.native import settle_object_qpos

    signs = task_signs(task, n)
    kq, kt = jax.random.split(key)
    q = jax.jit(jax.vmap(lambda k, sg: sample_object_qpos(k, scene, sg)))(
        jax.random.split(kq, n), signs)
    if settle_steps:
        q, _ = settle_object_qpos(scene, np.asarray(q), steps=settle_steps)
    make = jax.jit(jax.vmap(lambda k, sg, qq: surface_trial(k, scene, samples, sg, qpos=qq)))
    return make(jax.random.split(kt, n), signs, jnp.asarray(q, jnp.float32))
