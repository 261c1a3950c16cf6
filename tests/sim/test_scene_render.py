"""Renders of fixture scenes: depth buffer agrees with geometry.project at the contact pixel."""

import os

import jax
import mujoco
import numpy as np
import pytest

from crayon_jax import geometry
from crayon_jax.sim import fixtures, samplers
from crayon_jax.types import tree_index

pytestmark = pytest.mark.skipif(os.environ.get("MUJOCO_GL") not in ("egl", "osmesa"),
                                reason="needs MUJOCO_GL=egl (apt libegl1 libgl1); .ci/run sets it")


def test_depth_at_projected_contact_matches_projection():
    from crayon_jax.sim.render import SceneRenderer

    fx = fixtures.make_fixture("cabinet")
    sc = fx.make_scene("door_hinge")
    trials = samplers.batch(samplers.gt_trial, jax.random.PRNGKey(0), 4, sc,
                            fx.handles["door_hinge"])
    r = SceneRenderer(sc)
    try:
        for i in range(4):
            t = tree_index(trials, i)
            rgb, depth = r.render(np.asarray(t.object_qpos), t.camera)
            assert rgb.shape == (336, 336, 3) and rgb.dtype == np.uint8
            rc, z = geometry.project(t.pose.contact, t.camera)
            row, col = np.asarray(rc).astype(int)
            # the contact lies on the handle's front face, so the depth buffer sees it
            assert abs(float(depth[row, col]) - float(z)) < 0.02
            assert rgb[row, col].sum() > 0  # object, not background
    finally:
        r.close()



def test_gl_info_names_the_context_that_renders():
    from crayon_jax.sim.render import SceneRenderer

    fx = fixtures.make_fixture("cabinet")
    sc = fx.make_scene("door_hinge")
    t = tree_index(samplers.batch(samplers.gt_trial, jax.random.PRNGKey(0), 1, sc,
                                  fx.handles["door_hinge"]), 0)
    r = SceneRenderer(sc, 32, 32)
    try:
        info = r.gl_info()
        r.render(np.asarray(t.object_qpos), t.camera)
        assert r.gl_info() == info  # the same context before and after a render
    finally:
        r.close()
    assert set(info) == {"vendor", "renderer", "version"}
    assert info["renderer"].strip() and info["vendor"].strip()
    assert int(info["version"].split(".")[0]) >= 2  # MuJoCo needs OpenGL 2+ ("4.5 ...")


@pytest.mark.parametrize("name,joint", [("cabinet", "door_hinge"), ("chest", "lid_hinge")])
def test_two_pass_render_equals_mujoco_modes(name, joint):
    """render_all's one segmentation-mode pass for depth and ids equals MuJoCo's own depth and
    segmentation modes bit for bit (rgb too), with the hand hidden and in view."""
    from crayon_jax.sim.render import SceneRenderer

    fx = fixtures.make_fixture(name)
    sc = fx.make_scene(joint)
    trials = samplers.batch(samplers.gt_trial, jax.random.PRNGKey(1), 3, sc, fx.handles[joint])
    r = SceneRenderer(sc)
    try:
        for i in range(3):
            t = tree_index(trials, i)
            q = np.asarray(t.object_qpos)
            for hide in (True, False):
                full = np.asarray(sc.mj_model.qpos0).copy()
                full[sc.obj_qadr] = q
                full[sc.hand_qadr[:3]] = np.asarray(t.pose.contact) + 0.05  # hand near the part
                qq = q if hide else full
                rgb, depth, seg = r.render_all(qq, t.camera, hide_hand=hide)
                rgb0, depth0, seg0 = r.render_all_mujoco_modes(qq, t.camera, hide_hand=hide)
                np.testing.assert_array_equal(rgb, rgb0)
                np.testing.assert_array_equal(depth, depth0)
                np.testing.assert_array_equal(seg, seg0)
                _, _, geom = r.render_geoms(qq, t.camera, hide_hand=hide)
                rr = r.renderer  # MuJoCo's segmentation mode: (object id, object type)
                rr.enable_segmentation_rendering()
                rr.update_scene(r.data, camera=r.cam_id)
                raw = rr.render()
                rr.disable_segmentation_rendering()
                want = np.where(raw[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), raw[..., 0], -1)
                np.testing.assert_array_equal(geom, want)
                assert seg.dtype == np.int32 and (seg == -1).any() and (seg >= 0).any()
                hand_bodies = np.unique(sc.mj_model.geom_bodyid[np.asarray(sc.geom_is_hand)])
                assert np.isin(seg, hand_bodies).any() == (not hide)  # the hand seen iff shown
    finally:
        r.close()


def test_camera_set_per_view_matches_the_opencv_pose():
    """The renderer's compiled quaternion (one CPU program, not eager ops per view) puts
    MuJoCo's camera where the OpenCV pose says: cam_xmat = R_cv @ diag(1, -1, -1)."""
    from crayon_jax.sim.render import SceneRenderer

    fx = fixtures.make_fixture("chest")
    sc = fx.make_scene("lid_hinge")
    trials = samplers.batch(samplers.gt_trial, jax.random.PRNGKey(3), 5, sc,
                            fx.handles["lid_hinge"])
    r = SceneRenderer(sc, 32, 32)
    try:
        for i in range(5):
            t = tree_index(trials, i)
            r._prepare(np.asarray(t.object_qpos), t.camera, True, None)
            pose = np.asarray(t.camera.world_from_cam, np.float64)
            want = pose[:3, :3] @ np.diag([1.0, -1.0, -1.0])
            got = r.data.cam_xmat[r.cam_id].reshape(3, 3)
            np.testing.assert_allclose(got, want, atol=2e-6)
            np.testing.assert_allclose(r.data.cam_xpos[r.cam_id], pose[:3, 3], atol=1e-6)
            assert r.model.cam_quat[r.cam_id][0] >= 0  # the sign convention of mat_to_quat
    finally:
        r.close()
