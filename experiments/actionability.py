"""Actionability map of one object: GT-primitive success at every k-th pixel of a movable link.

  crayon-jax actionability --object 7221 --assets mjcf_assets --stride 4
  crayon-jax actionability --object cabinet --joint drawer_slide   # a fixture

Renders one protocol view (seeded), runs ``--samples`` GT trials (noise and finger axis
redrawn) per sampled pixel on the chosen backend, and writes ``<out>/<object>_<joint>.png``
(render | map overlay) and ``.npz`` (rate image, per-pixel successes and reason codes).
"""

from __future__ import annotations

import json

from experiments import _cli
from experiments._env import enable_compile_cache


def main(argv=None) -> None:
    p = _cli.Parser(description="per-pixel actionability map of one object")
    from crayon_jax.sim import config, fixtures

    p.add_argument("--object", required=True, help="converted object id, or a fixture name "
                   f"({', '.join(fixtures.FIXTURES)})")
    p.add_argument("--joint", default=None, help="movable joint (default: the first)")
    p.add_argument("--assets", default="mjcf_assets", help="converted objects")
    p.add_argument("--stride", type=int, default=4, help="every k-th pixel of the link")
    p.add_argument("--samples", type=int, default=4, help="GT trials per pixel")
    _cli.add_choice(p, "--task", ("pull", "push"), "pull")
    _cli.add_choice(p, "--preset", sorted(config.PRESETS), "strict", what="scoring preset")
    _cli.add_choice(p, "--backend", ("auto", "mjx", "native"), "auto")
    p.add_argument("--seed", type=int, default=0, help="view and trial seed")
    p.add_argument("--out", default="runs/actionability", help="output folder")
    a = p.parse_args(argv)
    out = _cli.check_writable(a.out)
    enable_compile_cache()  # $CRAYON_JAX_COMPILE_CACHE=off disables it

    import cv2
    import jax
    import jax.numpy as jnp
    import numpy as np

    from crayon_jax import constants, geometry
    from crayon_jax.data.actionability import actionability_map, overlay
    from crayon_jax.eval.sweep import resolve_backend
    from crayon_jax.sim import native, objects, policies, rollout
    from crayon_jax.sim.render import SceneRenderer

    if a.object in fixtures.FIXTURES:
        fx = fixtures.make_fixture(a.object)
        joints = sorted(fx.reach)
    else:
        _cli.check_dir(a.assets, "--assets", "convert objects first (crayon-jax convert ...), "
                       f"or pass a fixture name ({', '.join(fixtures.FIXTURES)})")
        with _cli.user_errors(f"--object {a.object}", FileNotFoundError, ValueError):
            asset = objects.load_asset(a.assets, a.object)
        joints = [j["name"] for j in asset.joints]
    joint = a.joint or joints[0]
    if joint not in joints:
        _cli.fail(f"--joint {joint!r}: {a.object} has no such movable joint"
                  f"{_cli.did_you_mean(joint, joints)} (joints: {', '.join(joints)})")
    scene = (fx.make_scene(joint) if a.object in fixtures.FIXTURES
             else objects.object_scene(asset, joint))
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
