"""Fingerprints (sha256 of every array) of the outputs a refactor must keep bitwise (issue 20).

  python benchmarks/fingerprint_outputs.py OUT.json [PARTS]   # PARTS: comma list, default all

Run from a checkout's root (a ``git worktree`` of the old commit gives the "before") with
converted objects in ``$CRAYON_ASSETS`` (default ``mjcf_assets``); compare two OUT files key by
key (``--compare A.json B.json``). Parts: ``trials`` (fixture GT / random / suction trials and
their native outcomes), ``mjx`` (MJX outcomes, finger and suction), ``tasks`` (MJX rotate
and pull_push TaskOutcomes, the snapshot path), ``surface`` (PartNet
surface trials), ``extract`` (extraction round trips, ``sample_poses``, ``pose_from_prompt``,
depth normals on renders), ``labels`` (data-label surfaces), ``data`` (the ``debug`` dataset's
shards) and ``trialset`` (the ``debug`` eval trial set). A shard's ``meta`` holds timings, so
it differs on every run. ~10 min on 2 CPU cores.
"""

import hashlib
import json
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ["CRAYON_JAX_COMPILE_CACHE"] = "off"
sys.path.insert(0, os.getcwd())

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

ASSETS = os.environ.get("CRAYON_ASSETS", "mjcf_assets")
FIXTURE_JOINTS = (("cabinet", "drawer_slide"), ("cabinet", "door_hinge"), ("chest", "lid_hinge"))


def digest(*trees) -> str:
    m = hashlib.sha256()
    for a in jax.tree_util.tree_leaves(trees):
        a = np.asarray(a)
        m.update(f"{a.dtype}{a.shape}".encode())
        m.update(repr(a.tolist()).encode() if a.dtype == object else
                 np.ascontiguousarray(a).tobytes())
    return m.hexdigest()[:16]


def _json_digest(x) -> str:
    return hashlib.sha256(json.dumps(x, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _samplers():
    try:
        from crayon_jax.sim import samplers
    except ImportError:  # before the rename (issue 20): sim/policies.py
        from crayon_jax.sim import policies as samplers
    return samplers


def _extraction():
    try:
        from crayon_jax.eval import extraction
    except ImportError:  # before the move out of experiments/
        from experiments import extract_eval as extraction
    return extraction


def trials(out):
    from crayon_jax.sim import config, fixtures, native

    samplers = _samplers()

    for i, (name, joint) in enumerate(FIXTURE_JOINTS):
        fx = fixtures.make_fixture(name)
        s = fx.make_scene(joint, scale=1.0)
        gt = samplers.batch(samplers.gt_trial, jax.random.PRNGKey(100 + i), 16, s,
                            fx.handles[joint], task="mixed")
        rd = samplers.batch(samplers.random_trial, jax.random.PRNGKey(200 + i), 16, s,
                            fx.collision_geoms, task="mixed")
        ss = fx.make_scene(joint, scale=1.0, suction=True)
        su = samplers.batch(samplers.suction_trial, jax.random.PRNGKey(300 + i), 8, ss,
                            fx.handles[joint], task="mixed")
        fn = native.make_native_rollout_fn(s, config.get_preset("strict"))
        out.update({f"gt_trial/{joint}": digest(gt), f"random_trial/{joint}": digest(rd),
                    f"suction_trial/{joint}": digest(su),
                    f"native_out_gt/{joint}": digest(fn(gt)),
                    f"native_out_rand/{joint}": digest(fn(rd))})


def mjx(out):
    from crayon_jax.sim import config, fixtures, rollout

    samplers = _samplers()

    fx = fixtures.make_fixture("cabinet")
    for joint, suction in (("drawer_slide", False), ("door_hinge", True)):
        s = fx.make_scene(joint, scale=1.0, suction=suction)
        sampler = samplers.suction_trial if suction else samplers.gt_trial
        tr = samplers.batch(sampler, jax.random.PRNGKey(7), 8, s, fx.handles[joint],
                            task="mixed")
        fn = rollout.make_rollout_fn(s, config.get_preset("strict"))
        out[f"mjx_out/{joint}/suction={suction}"] = digest(fn(tr))


def tasks(out):
    from crayon_jax.sim import config, fixtures, task_gt
    from crayon_jax.sim import tasks as task_lib

    samplers = _samplers()
    proto = config.get_preset("strict")
    fx = fixtures.make_fixture("cabinet")
    s = fx.make_scene("door_hinge", scale=1.0)
    tr = samplers.batch(samplers.gt_trial, jax.random.PRNGKey(9), 4, s, fx.handles["door_hinge"],
                        task="mixed")
    for task in ("rotate", "pull_push"):  # the snapshot-free and the snapshot program
        tt = task_gt.task_trials(s, proto.sim, tr, task)
        out[f"task_out/{task}"] = digest(task_lib.make_task_rollout_fn(s, proto, task)(tt))


def surface(out):
    try:
        from crayon_jax.sim import partnet
    except ImportError:  # before the rename (issue 20): sim/objects.py
        from crayon_jax.sim import objects as partnet

    for oid in ("7221", "40147"):
        a = partnet.load_asset(ASSETS, oid)
        scn = partnet.object_scene(a, a.joints[0]["name"])
        smp = partnet.link_surface_samples(scn, 256, seed=0)
        out[f"surface_trials/{oid}"] = digest(
            partnet.surface_trials(jax.random.PRNGKey(5), scn, smp, 8, settle_steps=50))
        out[f"surface_trial/{oid}"] = digest(
            partnet.surface_trial(jax.random.PRNGKey(6), scn, smp, 1.0))


def extract(out):
    from crayon_jax import geometry
    from crayon_jax.prompts import draw, lift
    from crayon_jax.types import tree_index

    ex = _extraction()
    views = ex.render_views(ASSETS, ("40147", "7221", "100189"), views_per_object=2, seed=3)
    rng = np.random.default_rng(0)
    for j, v in enumerate(views):
        out[f"sample_poses/{j}"] = digest(ex.sample_poses(v, 16, rng))
    for hand, seed in ((False, 11), (True, 12)):
        recs = ex.round_trip(views, n_prompts=24, seed=seed, hand=hand)
        out[f"round_trip/hand={hand}"] = _json_digest(recs)
        out[f"round_trip_summary/hand={hand}"] = _json_digest(ex.summarize(recs))
    for j, v in enumerate(views):
        p = ex.sample_poses(v, 4, np.random.default_rng(j))
        if p is None:
            continue
        prs = jax.tree_util.tree_map(np.asarray, draw.prompt_from_pose(p, v["camera"]))
        for i in range(4):
            pose, valid, info = lift.pose_from_prompt(tree_index(prs, i), v["depth"], v["camera"])
            out[f"pose_from_prompt/{j}/{i}"] = digest(pose, valid, info["normal_cam"],
                                                      info["point_cam"])
        K = np.asarray(v["camera"].K)
        out[f"lift_normals/{j}"] = digest(lift.depth_normals(jnp.asarray(v["depth"],
                                                                         jnp.float32),
                                                             jnp.asarray(K)))
        if hasattr(ex, "depth_normals"):
            out[f"ee_normals/{j}"] = digest(ex.depth_normals(v["depth"], K))
        else:
            out[f"ee_normals/{j}"] = digest(
                geometry.surface_normals(geometry.depth_points(v["depth"], K), 0.0)[0])


def labels(out):
    try:
        from crayon_jax.data import candidates as lb
    except ImportError:  # before the rename (issue 20): data/labels.py
        from crayon_jax.data import labels as lb

    views = _extraction().render_views(ASSETS, ("40147",), views_per_object=2, seed=4)
    for j, v in enumerate(views):
        K = np.asarray(v["camera"].K, np.float64)
        W = np.asarray(v["camera"].world_from_cam, np.float64)
        good = v["target"] & np.isfinite(v["depth"])
        pts, nrm, ok = lb.surface(v["depth"], good, K, W)
        out[f"labels_surface/{j}"] = digest(pts, nrm[ok], ok)
        out[f"labels_backproject/{j}"] = digest(lb.backproject(v["depth"], K, W))


def _npz_dir(out, prefix, root):
    for f in sorted(Path(root).rglob("*.npz")):
        z = np.load(f, allow_pickle=False)
        for k in sorted(z.files):
            out[f"{prefix}/{f.name}/{k}"] = digest(z[k])


def data(out):
    from crayon_jax.data.config import get_config
    from crayon_jax.data.generate import generate

    d = tempfile.mkdtemp()
    generate(get_config("debug"), d, progress=False)
    _npz_dir(out, "data", d)


def trialset(out):
    from crayon_jax.eval import trialset as ts

    d = tempfile.mkdtemp()
    ts.build(ts.get_config("debug"), d, progress=False)
    _npz_dir(out, "trialset", d)


PARTS = dict(trials=trials, mjx=mjx, tasks=tasks, surface=surface, extract=extract, labels=labels,
             data=data, trialset=trialset)


def compare(a_path, b_path) -> int:
    a, b = json.loads(Path(a_path).read_text()), json.loads(Path(b_path).read_text())
    common = sorted(set(a) & set(b))
    diff = [k for k in common if a[k] != b[k]]
    print(f"{len(common)} common keys, {len(diff)} differ: {diff}")
    print(f"{len(set(a) - set(b))} keys only in {a_path}, {len(set(b) - set(a))} only in "
          f"{b_path}")
    return len(diff)


def main(argv):
    if argv[0] == "--compare":
        return compare(argv[1], argv[2])
    path, parts = Path(argv[0]), (argv[1].split(",") if len(argv) > 1 else list(PARTS))
    out = json.loads(path.read_text()) if path.exists() else {}
    t0 = time.time()
    for p in parts:
        PARTS[p](out)
        print(f"{p}: {time.time() - t0:.0f} s", flush=True)
        path.write_text(json.dumps(out, indent=0, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
