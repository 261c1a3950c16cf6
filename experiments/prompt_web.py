"""Serves the crayon drawing page on renders of converted objects (or the procedural cabinet).

  crayon-jax web --ids 7221,40147 --port 8765
  crayon-jax web --ids cabinet,chest        # the procedural fixtures: no data needed
  # then open http://127.0.0.1:8765/ ; Ctrl-C stops it

Converted objects must be converted first (``crayon-jax convert ../shared/partnet_mobility
--ids 7221,40147``); an offscreen GL backend is picked unless ``MUJOCO_GL`` is set.

Each object gets ``--views`` random protocol views (``eval.extraction.render_views``). The page's
"extract + lift" button reads the drawn crayons (``prompts.extract``), lifts them with the
render's depth (``prompts.lift``, the placeholder until a trained policy is plugged into
``web.server.make_server(policy=...)``) and draws the lifted pose's prompt back.
"""

from __future__ import annotations

from experiments import _cli


def main(argv=None) -> None:
    ap = _cli.Parser(description=__doc__.splitlines()[0])
    ap.add_argument("--assets", default="mjcf_assets", help="converted objects")
    _cli.add_list(ap, "--ids", ["7221", "40147"], help="converted objects or fixtures "
                  "(cabinet, chest) to render")
    ap.add_argument("--views", type=int, default=2, help="renders per object")
    ap.add_argument("--seed", type=int, default=0, help="view seed")
    ap.add_argument("--host", default="127.0.0.1", help="address to serve on")
    ap.add_argument("--port", type=int, default=8765, help="port to serve on")
    args = ap.parse_args(argv)
    from crayon_jax.eval.extraction import render_views
    from crayon_jax.prompts.web import server
    from crayon_jax.sim import fixtures

    fx = [i for i in args.ids if i in fixtures.FIXTURES]
    ids = _cli.check_assets(args.assets, [i for i in args.ids if i not in fx])
    views = {f"{v['oid']}-{v['joint']}-{v['view']}": server.View(v["rgb"], v["depth"],
                                                               v["camera"])
             for v in render_views(args.assets, ids, args.views, args.seed)}
    for name in fx:
        views.update(_fixture_views(name, args.views, args.seed))
    try:
        srv = server.make_server(views, args.host, args.port)
    except OSError as e:
        _cli.fail(f"--host {args.host} --port {args.port}: cannot serve there ({e.strerror}); "
                  "pass another --port")
    host, port = srv.server_address[:2]
    print(f"serving {len(views)} renders on http://{host}:{port}/ (Ctrl-C stops)")
    try:
        srv.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        srv.server_close()


def _fixture_views(name: str, n: int, seed: int) -> dict:
    """``n`` protocol views of each movable joint of a procedural fixture, closed, as the
    page's ``{name: View}``."""
    import jax

    from crayon_jax import geometry
    from crayon_jax.prompts.web import server
    from crayon_jax.sim import fixtures
    from crayon_jax.sim.render import SceneRenderer

    fx, out = fixtures.make_fixture(name), {}
    for i, joint in enumerate(sorted(fx.reach)):
        scene = fx.make_scene(joint)
        r = SceneRenderer(scene)
        for v in range(n):
            cam = geometry.sample_camera(jax.random.PRNGKey(seed * 1000 + 10 * i + v),
                                         scene.scale)
            rgb, depth = r.render(scene.mj_model.qpos0[scene.obj_qadr], cam)
            out[f"{name}-{joint}-{v}"] = server.View(rgb, depth, cam)
        r.close()
    return out


if __name__ == "__main__":
    main()
