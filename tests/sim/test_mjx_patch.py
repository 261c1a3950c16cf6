"""MJX hull collision fixes (sim/mjx_patch.py): outward face normals, shared kernels, buckets."""

import dataclasses
import itertools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx
from mujoco.mjx._src import mesh as mjx_mesh

from crayon_jax.sim import config, mjx_patch, partnet, rollout, samplers
from crayon_jax.sim import plan as trial_plan
from crayon_jax.sim import scene as scene_lib

# the converter's hulls as they are (no contact-pair budget merging them)
ALL_HULLS = dataclasses.replace(config.SimConfig(), max_link_hulls=0, max_parent_hulls=0)

def _hull_ids(m: mujoco.MjModel) -> list[int]:
    return sorted({int(m.geom_dataid[g]) for g in range(m.ngeom)
                   if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH and m.geom_group[g] == 3})


def test_face_normals_are_outward_on_7221(ci_converted):
    """Every hull face plane has all hull vertices behind it (to 2 mm); MJX's own preprocessing
    puts vertices up to > 0.1 m in front of some face (the cause of the missed contacts)."""
    root, _ = ci_converted
    asset = partnet.load_asset(root, "7221")
    sc = partnet.object_scene(asset, asset.joints[0]["name"], sim=ALL_HULLS)
    m = sc.mj_model
    ids = _hull_ids(m)
    assert len(ids) >= 8
    ours = [mjx_patch.hull_face_violation(mjx_patch.convex_mesh(m, i)) for i in ids]
    assert max(ours) < 2e-3, ours
    with pytest.warns(UserWarning, match="coplanar face"):
        stock = [mjx_patch.hull_face_violation(mjx_mesh.convex(m, i)) for i in ids]
    assert max(stock) > 0.1, ("MJX's hull normals look fixed upstream; "
                              f"sim/mjx_patch.convex_mesh may be unnecessary now: {stock}")
    # the scene's MJX model carries the corrected hulls
    got = [mjx_patch.hull_face_violation(sc.mjx_model._impl.mesh_convex[i]) for i in ids]
    np.testing.assert_allclose(got, ours)


# ~60 s: the default suite's MJX rollouts all run the shared kernels (hull_buckets 1) and
# test_objects.py checks them against native MuJoCo; this per-contact comparison with MJX's
# own kernels runs in the slow target
@pytest.mark.slow
def test_shared_kernels_give_mjx_contacts(ci_converted):
    """Shared (padded, bucketed) kernels return the same contacts as MJX's per-hull kernels."""
    root, _ = ci_converted
    asset = partnet.load_asset(root, "7221")
    joint = asset.joints[0]["name"]
    full = partnet.object_scene(asset, joint)
    # four hulls of the door and the body, with different sizes (cheap to compile both ways)
    hulls = ("link_0_hull1", "link_0_hull3", "link_0_hull7", "link_1_hull2")
    sc = scene_lib.build_scene(asset.spec(), joint, collision_geoms=hulls)
    trials = samplers.batch(partnet.surface_trial, jax.random.PRNGKey(1), 12, full,
                            partnet.link_surface_samples(full, n=256))
    sim = config.SimConfig()

    def grasp_qpos(tr):  # hand at contact depth: fingers and palm touch the door
        plan = trial_plan.make_plan(sc, sim, tr)
        q = trial_plan.initial_qpos(sc, plan)
        return q.at[sc.hand_qadr[:3]].set(plan.grasp)

    qs = jax.vmap(grasp_qpos)(trials)
    m = sc.mjx_model

    def contacts(shared):
        def f(q):  # mjx.forward looks collision_driver.collision up at trace time
            with mjx_patch.shared_hull_kernels(shared, buckets=2):
                d = mjx.forward(m, mjx.make_data(m).replace(qpos=q))
            c = d._impl.contact
            return c.dist, c.pos, c.geom
        return [np.asarray(x) for x in jax.jit(jax.vmap(f))(qs)]

    stock, shared = contacts(False), contacts(True)
    n_touch = 0
    for i in range(qs.shape[0]):
        def by_pair(dist, pos, geom):
            out = {}
            for k in range(dist.shape[0]):
                out.setdefault(tuple(geom[k]), []).append((dist[k], *pos[k]))
            return {p: np.array(sorted(v)) for p, v in out.items()}
        a = by_pair(stock[0][i], stock[1][i], stock[2][i])
        b = by_pair(shared[0][i], shared[1][i], shared[2][i])
        assert a.keys() == b.keys()
        for p in a:
            np.testing.assert_allclose(b[p], a[p], atol=2e-5)
        n_touch += int(np.any(stock[0][i] < 0))
    assert n_touch >= 3, n_touch  # the comparison covers real penetrations


def _padded_work(part: np.ndarray, costs: np.ndarray) -> int:
    return sum(int(np.sum(part == b)) * int(costs[part == b].max()) for b in set(part))


@pytest.mark.slow  # two whole-trial compiles (~48 s on 2 cores); contacts are checked above
def test_shared_kernels_rollout_equals_per_hull(ci_converted):
    """Whole MJX trials (suction, 3763) with shared kernels match MJX's per-hull kernels.

    A free-running scan caught a bug that single forward passes did not (a traced gather of the
    padded hulls returned no contacts inside the loop); the hulls now enter as constants.
    """
    root, _ = ci_converted
    asset = partnet.load_asset(root, "3763")
    sc = partnet.object_scene(asset, asset.joints[0]["name"], suction=True)
    trials = samplers.batch(partnet.surface_trial, jax.random.PRNGKey(0), 4, sc,
                            partnet.link_surface_samples(sc, n=256))
    base = config.get_preset("strict")
    outs = []
    for k in (0, 1):  # MJX's per-hull kernels vs one shared kernel (the default)
        proto = base.with_sim(hull_buckets=k)
        outs.append(rollout.make_rollout_fn(sc, proto)(trials))
    per_hull, shared = outs
    np.testing.assert_array_equal(shared.reason, per_hull.reason)
    np.testing.assert_array_equal(shared.first_contact_body, per_hull.first_contact_body)
    np.testing.assert_allclose(shared.joint_delta, per_hull.joint_delta, atol=2e-3)
    assert np.mean(np.asarray(per_hull.success)) >= 0.5  # the trials make contact and move


def test_partition_meshes_is_optimal():
    """The bucket DP matches brute force over every assignment of meshes to <= k buckets."""
    rng = np.random.default_rng(0)
    for _ in range(20):
        costs = rng.integers(10, 300, rng.integers(1, 8))
        for k in (1, 2, 3):
            part = np.array(mjx_patch.partition_meshes([int(c) for c in costs], k))
            assert len(set(part)) <= k
            best = min(_padded_work(np.array(p), costs)
                       for p in itertools.product(range(k), repeat=len(costs)))
            assert _padded_work(part, costs) == best


def test_stack_meshes_pads_without_changing_support(ci_converted):
    """Padding repeats entries: every padded hull has the same support in any direction."""
    root, _ = ci_converted
    asset = partnet.load_asset(root, "7221")
    sc = partnet.object_scene(asset, asset.joints[0]["name"], sim=ALL_HULLS)
    meshes = [sc.mjx_model._impl.mesh_convex[i] for i in _hull_ids(sc.mj_model)[:5]]
    st = mjx_patch.stack_meshes(meshes)
    dirs = jax.random.normal(jax.random.PRNGKey(0), (32, 3))
    for j, c in enumerate(meshes):
        np.testing.assert_allclose(jnp.max(st.vert[j] @ dirs.T, axis=0),
                                   jnp.max(c.vert @ dirs.T, axis=0), rtol=1e-6)
        assert set(map(tuple, np.asarray(st.face_normal[j]).round(6))) == set(
            map(tuple, np.asarray(c.face_normal).round(6)))
    assert st.vert.shape[0] == 5 and st.edge.shape[1] == max(c.edge.shape[0] for c in meshes)


def test_mjx_internals_are_those_the_patch_was_written_for():
    """Fails loudly on an MJX upgrade: re-run this file's tests on the new MJX, then bump
    ``mjx_patch.MJX_VERSION`` (and the pyproject pin) together."""
    assert mjx_patch.check_internals() == []


def test_guard_names_a_missing_internal(monkeypatch):
    from mujoco.mjx._src import collision_driver

    monkeypatch.delattr(collision_driver, "_contact_groups")
    monkeypatch.setattr(mjx_patch, "_CHECKED", None)
    assert mjx_patch.check_internals() == [
        "mujoco.mjx._src.collision_driver._contact_groups is gone"]
    with pytest.raises(RuntimeError, match="_contact_groups is gone"):
        with mjx_patch.shared_hull_kernels():
            pass
    assert collision_driver.collision is mjx_patch._STOCK_COLLISION  # nothing was patched
    monkeypatch.setattr(mjx_patch, "_CHECKED", None)


def _ridge_pair(qpos):
    """MJX's box-hull narrow phase inputs for a 2 x 6 cm pad (box) at free-joint ``qpos``
    over a 10 cm bar hull turned 45 deg about its long x axis (a ridge along x at the top),
    and the model, data."""
    from mujoco.mjx._src.collision_types import ConvexInfo

    v = np.array([[x, y, z] for x in (-0.05, 0.05) for y in (-0.01, 0.01)
                  for z in (-0.01, 0.01)])
    xml = f"""<mujoco><asset><mesh name="bar" vertex="{' '.join(map(str, v.ravel()))}"/>
    </asset><worldbody><geom name="hull" type="mesh" mesh="bar" euler="45 0 0"/>
    <body><freejoint/><geom name="pad" type="box" size="0.01 0.03 0.002"/></body>
    </worldbody></mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    d.qpos[:7] = qpos
    mujoco.mj_forward(m, d)
    gb, gh = m.geom("pad").id, m.geom("hull").id
    box = mjx_patch.box_info(d.geom_xpos[gb], d.geom_xmat[gb], m.geom_size[gb])
    hull = ConvexInfo(d.geom_xpos[gh], d.geom_xmat[gh].reshape(3, 3), m.geom_size[gh],
                      **vars(mjx_patch.convex_mesh(m, int(m.geom_dataid[gh]))))
    return box, hull


def test_edge_contacts_become_the_line_they_touch_along():
    """A pad lying (tilted 0.05 rad) across a ridge touches it along a 2 cm line; MJX's
    narrow phase gives one point (an edge contact: slots 1-3 empty). ``edge_as_points``
    adds the line's other end (2 points, 2 cm apart along the ridge, same depth); a pad
    crossing the ridge at a point stays one point; a face contact passes unchanged."""
    from mujoco.mjx._src import collision_convex as mjx_cc

    along = [0.00231, -0.00976, 0.01564, 0.99944, 0.00538, -0.02317, 0.02339]
    cross = [0.00536, -7e-05, 0.01564, 0.99152, -0.00091, -0.07058, -0.10912]
    for qpos, n_pts in ((along, 2), (cross, 1)):
        box, hull = _ridge_pair(qpos)
        dist, pos, n = mjx_cc._convex_convex(box, hull)
        dist = np.asarray(dist)
        assert dist[0] < 0 and np.all(dist[1:] == 1.0), dist  # MJX: one point
        d2, p2 = (np.asarray(x) for x in mjx_patch.edge_as_points(box, hull, dist, pos, n))
        assert np.all(d2[:n_pts] == dist[0]) and np.all(d2[n_pts:] == 1.0), d2
        np.testing.assert_array_equal(p2[0], np.asarray(pos)[0])
        if n_pts == 2:
            assert abs(p2[1, 0] - p2[0, 0]) > 0.015 and np.all(np.abs(p2[:2, 1]) < 1e-3), p2
    # flat on a face of the bar (not turned): MJX clips a patch, left as it is
    box, hull = _ridge_pair([0.0, 0.0, 0.0115, 1.0, 0.0, 0.0, 0.0])
    hull = hull.replace(mat=np.eye(3))
    dist, pos, n = mjx_cc._convex_convex(box, hull)
    assert np.sum(np.asarray(dist) < 0) == 4
    d2, p2 = mjx_patch.edge_as_points(box, hull, dist, pos, n)
    np.testing.assert_array_equal(d2, dist)
    np.testing.assert_array_equal(p2, pos)


def test_line_contacts_are_switched_on_while_tracing_only():
    sim = dataclasses.replace(config.SimConfig(), mjx_line_contacts=True)
    assert not mjx_patch._LINE[0]
    with rollout.simulation_context(sim):
        assert mjx_patch._LINE[0]
    assert not mjx_patch._LINE[0]
    with rollout.simulation_context(config.SimConfig()):
        assert not mjx_patch._LINE[0]
