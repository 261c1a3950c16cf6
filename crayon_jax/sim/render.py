"""Host-side rendering of a scene from a protocol camera (MuJoCo's renderer; EGL/OSMesa)."""

from __future__ import annotations

import copy

import mujoco
import numpy as np

from crayon_jax import geometry
from crayon_jax.sim.scene import Scene
from crayon_jax.types import Camera


class SceneRenderer:
    """Renders RGB and metric depth of a scene at given joint values from a Camera.

    The camera's OpenCV pose is converted to MuJoCo's convention (``cam_to_mujoco_quat``) and
    written into the scene's ``protocol`` camera; fovy is the protocol's 35 degrees, so pixel
    coordinates agree with ``geometry.project`` (tested).

    Args:
      scene: the compiled scene (its ``mj_model`` is copied, not modified).
      height, width: image size.
    """

    def __init__(self, scene: Scene, height: int = 336, width: int = 336):
        self.scene = scene
        self.model = copy.copy(scene.mj_model)  # camera pose is written per render
        self.model.vis.global_.offwidth = max(self.model.vis.global_.offwidth, width)
        self.model.vis.global_.offheight = max(self.model.vis.global_.offheight, height)
        self.data = mujoco.MjData(self.model)
        self.renderer = mujoco.Renderer(self.model, height, width)
        self.cam_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, "protocol")

    def render(self, qpos: np.ndarray, camera: Camera, hide_hand: bool = True
               ) -> tuple[np.ndarray, np.ndarray]:
        """Renders one view.

        Args:
          qpos: full qpos ``[nq]`` (e.g. ``rollout.initial_qpos``), or object qpos
            ``[n_obj_q]`` (the hand is then parked out of view).
          camera: unbatched Camera.
          hide_hand: move the hand out of view (the paper's images show the object only).

        Returns:
          rgb ``[H, W, 3]`` uint8 and depth ``[H, W]`` float32 (m, camera-frame z).
        """
        m, d, sc = self.model, self.data, self.scene
        qpos = np.asarray(qpos, np.float64)
        if qpos.shape[0] == sc.n_obj_q:
            full = m.qpos0.copy()
            full[sc.obj_qadr] = qpos
            qpos = full
        d.qpos[:] = qpos
        if hide_hand:
            d.qpos[sc.hand_qadr[:3]] = [0.0, 0.0, -50.0]
        pose = np.asarray(camera.world_from_cam)
        m.cam_pos[self.cam_id] = pose[:3, 3]
        m.cam_quat[self.cam_id] = np.asarray(geometry.cam_to_mujoco_quat(pose))
        m.cam_fovy[self.cam_id] = float(
            np.degrees(2 * np.arctan(0.5 * self.renderer.height / float(camera.K[1, 1]))))
        mujoco.mj_forward(m, d)
        self.renderer.update_scene(d, camera=self.cam_id)
        rgb = self.renderer.render().copy()
        self.renderer.enable_depth_rendering()
        self.renderer.update_scene(d, camera=self.cam_id)
        depth = self.renderer.render().copy()
        self.renderer.disable_depth_rendering()
        # MuJoCo's depth buffer gives distance along the optical axis, i.e. camera-frame z.
        return rgb, depth.astype(np.float32)

    def close(self) -> None:
        """Frees the GL context."""
        self.renderer.close()
