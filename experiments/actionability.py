"""Actionability map of one object: GT-primitive success at every k-th pixel of a movable link.

  python -m experiments.actionability --object 7221 --assets mjcf_assets --stride 4
  python -m experiments.actionability --object cabinet --joint drawer_slide   # a fixture

Renders one protocol view (seeded), runs ``--samples`` GT trials (noise and finger axis
redrawn) per sampled pixel on the chosen backend, and writes ``<out>/<object>_<joint>.png``
(render | map overlay) and ``.npz`` (rate image, per-pixel successes and reason codes).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from experiments._env import enable_compile_cache, setup_gl


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description="per-pixel actionability map of one object")
    p.add_argument("--object", required=True, help="converted object id, or a fixture name")
    p.add_argument("--joint", default=None, help="movable joint (default: the first)")
    p.add_argument("--assets", default="mjcf_assets")
    p.add_argument("--stride", type=int, default=4)
    p.add_argument("--samples", type=int, default=4)
    p.add_argument("--task", default="pull", choices=("pull", "push"))
    p.add_argument("--preset", default="strict")
    p.add_argument("--backend", default="auto")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="runs/actionability")
    a = p.parse_args(argv)
    setup_gl()
    enable_compile_cache()  # $CRAYON_JAX_COMPILE_CACHE=off disables it

    import cv2
    import jax
    import jax.numpy as jnp
    import numpy as np

    from crayon_jax import constants, geometry
    from crayon_jax.data.actionability import actionability_map, overlay
    from crayon_jax.eval.sweep import resolve_backend
    from crayon_jax.sim import config, fixtures, native, objects, policies, rollout
    from crayon_jax.sim.render import SceneRenderer

    if a.object in fixtures.FIXTURES:
        fx = fixtures.make_fixture(a.object)
        joint = a.joint or sorted(fx.reach)[0]
        scene = fx.make_scene(joint)
    else:
        asset = objects.load_asset(a.assets, a.object)
        joint = a.joint or asset.joints[0]["name"]
        scene = objects.object_scene(asset, joint)
    sign = constants.TASK_SIGN[a.task]
    key = jax.random.PRNGKey(a.seed)
    kq, kc = jax.random.split(key)
    q = np.asarray(policies.sample_object_qpos(kq, scene, jnp.float32(sign)))[None]
    q, _ = native.settle_object_qpos(scene, q)
    cam = geometry.sample_camera(kc, scene.scale)
    r = SceneRenderer(scene)
    rgb, depth, seg = r.render_all(q[0], cam)
    r.close()
    proto = config.get_preset(a.preset)
    backend = resolve_backend(a.backend)
    fn = (rollout.make_rollout_fn(scene, proto) if backend == "mjx"
          else native.make_native_rollout_fn(scene, proto))
    amap = actionability_map(fn, scene, q[0], cam, depth, seg, stride=a.stride,
                             samples=a.samples, task_sign=sign, seed=a.seed)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    stem = out / f"{a.object}_{joint}"
    cv2.imwrite(str(stem.with_suffix(".png")),
                np.concatenate([rgb, overlay(rgb, amap)], 1)[..., ::-1])
    np.savez_compressed(stem.with_suffix(".npz"), rate=amap.rate, pixels=amap.pixels,
                        success=amap.success, reason=amap.reason, rgb=rgb)
    reasons = {constants.REASONS[i]: int((amap.reason == i).sum())
               for i in np.unique(amap.reason)}
    print(json.dumps(dict(object=a.object, joint=joint, backend=backend, pixels=len(amap.pixels),
                          trials=int(amap.success.size), mean_rate=float(amap.success.mean()),
                          reasons=reasons, png=str(stem.with_suffix(".png")))))


if __name__ == "__main__":
    main()
