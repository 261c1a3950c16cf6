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

    import jax
    import jax.numpy as jnp
    import numpy as np

    from crayon_jax import constants, fileio, geometry
    from crayon_jax.data.actionability import actionability_map, overlay
    from crayon_jax.eval.sweep import resolve_backend
    from crayon_jax.sim import native, partnet, rollout, samplers
    from crayon_jax.sim.render import SceneRenderer

    if a.object in fixtures.FIXTURES:
        fx = fixtures.make_fixture(a.object)
        joints = sorted(fx.reach)
    else:
        _cli.check_dir(a.assets, "--assets", "convert objects first (crayon-jax convert ...), "
                       f"or pass a fixture name ({', '.join(fixtures.FIXTURES)})")
        with _cli.user_errors(f"--object {a.object}", FileNotFoundError, ValueError):
            asset = partnet.load_asset(a.assets, a.object)
        joints = [j["name"] for j in asset.joints]
    joint = a.joint or joints[0]
    if joint not in joints:
        _cli.fail(f"--joint {joint!r}: {a.object} has no such movable joint"
                  f"{_cli.did_you_mean(joint, joints)} (joints: {', '.join(joints)})")
    scene = (fx.make_scene(joint) if a.object in fixtures.FIXTURES
             else partnet.object_scene(asset, joint))
    sign = constants.TASK_SIGN[a.task]
    key = jax.random.PRNGKey(a.seed)
    kq, kc = jax.random.split(key)
    q = np.asarray(samplers.sample_object_qpos(kq, scene, jnp.float32(sign)))[None]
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
    stem = out / f"{a.object}_{joint}"
    title = (f"{a.object} / {joint}: {a.task}, {a.preset} preset, {backend}; mean success "
             f"{float(amap.success.mean()):.2f} over {len(amap.pixels)} pixels x {a.samples}")
    _figure(rgb, overlay(rgb, amap), amap.rate, title, stem.with_suffix(".png"))
    fileio.write_npz(stem.with_suffix(".npz"), dict(
        rate=amap.rate, pixels=amap.pixels, success=amap.success, reason=amap.reason, rgb=rgb),
        compressed=True)
    reasons = {constants.REASONS[i]: int((amap.reason == i).sum())
               for i in np.unique(amap.reason)}
    print(json.dumps(dict(object=a.object, joint=joint, backend=backend, pixels=len(amap.pixels),
                          trials=int(amap.success.size), mean_rate=float(amap.success.mean()),
                          reasons=reasons, png=str(stem.with_suffix(".png")))))


def _figure(rgb, over, rate, title: str, path) -> None:
    """``path``: the render beside the map overlay, with a colour bar of the success rate
    and a title saying what was measured."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from crayon_jax import fileio

    fig, ax = plt.subplots(1, 2, figsize=(9.6, 4.6), constrained_layout=True)
    ax[0].imshow(rgb)
    ax[0].set_title("render")
    ax[1].imshow(over)
    # the colour bar of the rate; the overlay holds the same values drawn over the render
    im = ax[1].imshow(rate, cmap="viridis", vmin=0, vmax=1, alpha=0.0)
    ax[1].set_title("GT success per sampled pixel")
    for x in ax:
        x.axis("off")
    fig.colorbar(im, ax=ax[1], fraction=0.046, label="success rate").solids.set_alpha(1)
    fig.suptitle(title, fontsize=9)
    with fileio.atomic_open(path) as f:
        fig.savefig(f, dpi=100, format="png")
    plt.close(fig)


if __name__ == "__main__":
    main()
