"""Host-side rendering of a scene from a protocol camera (MuJoCo's renderer; EGL/OSMesa)."""

from __future__ import annotations

import copy

import mujoco
import numpy as np

from crayon_jax import geometry
from crayon_jax.sim.scene import Scene
from crayon_jax.types import Camera


class SceneRenderer:
    """Renders RGB, metric depth and segmentation of a scene at given joint values from a Camera.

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
        self._light0 = self.model.light_diffuse.copy()
        self._ambient0 = self.model.vis.headlight.ambient.copy()

    def _prepare(self, qpos: np.ndarray, camera: Camera, hide_hand: bool,
                 rng: np.random.Generator | None) -> None:
        m, d, sc = self.model, self.data, self.scene
        qpos = np.asarray(qpos, np.float64)
        if qpos.shape[0] == sc.n_obj_q:
            full = m.qpos0.copy()
            full[sc.obj_qadr] = qpos
            qpos = full
        if qpos.shape != (m.nq,):
            raise ValueError(f"render: qpos has shape {qpos.shape}; expected ({m.nq},) or "
                             f"({sc.n_obj_q},) object joint values")
        d.qpos[:] = qpos
        if hide_hand:
            d.qpos[sc.hand_qadr[:3]] = [0.0, 0.0, -50.0]
        pose = np.asarray(camera.world_from_cam)
        m.cam_pos[self.cam_id] = pose[:3, 3]
        m.cam_quat[self.cam_id] = np.asarray(geometry.cam_to_mujoco_quat(pose))
        m.cam_fovy[self.cam_id] = float(
            np.degrees(2 * np.arctan(0.5 * self.renderer.height / float(camera.K[1, 1]))))
        if rng is None:
            m.light_diffuse[:] = self._light0
            m.vis.headlight.ambient[:] = self._ambient0
        else:  # small lighting jitter (the SAPIEN base jitters ambient in U[0.48, 0.52])
            m.light_diffuse[:] = self._light0 * rng.uniform(0.9, 1.1, (m.nlight, 1))
            m.vis.headlight.ambient[:] = rng.uniform(0.48, 0.52)
        mujoco.mj_forward(m, d)

    def render(self, qpos: np.ndarray, camera: Camera, hide_hand: bool = True,
               rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Renders one view.

        Args:
          qpos: full qpos ``[nq]`` (e.g. ``plan.initial_qpos``), or object qpos
            ``[n_obj_q]`` (the hand is then parked out of view).
          camera: unbatched Camera.
          hide_hand: move the hand out of view (the paper's images show the object only).
          rng: if given, jitter the lights slightly (data generation); else nominal lights.

        Returns:
          rgb ``[H, W, 3]`` uint8 and depth ``[H, W]`` float32 (m, camera-frame z).
        """
        rgb, depth, _ = self.render_all(qpos, camera, hide_hand, rng, segmentation=False)
        return rgb, depth

    def render_all(self, qpos: np.ndarray, camera: Camera, hide_hand: bool = True,
                   rng: np.random.Generator | None = None, segmentation: bool = True
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Renders RGB, metric depth and per-pixel body ids of one view.

        Returns:
          rgb ``[H, W, 3]`` uint8, depth ``[H, W]`` float32 (camera-frame z, m; the far plane
          where nothing is hit), seg ``[H, W]`` int32 MuJoCo body id of the geom seen at each
          pixel, -1 for background (``None`` if ``segmentation`` is False).
        """
        self._prepare(qpos, camera, hide_hand, rng)
        r, d = self.renderer, self.data
        r.update_scene(d, camera=self.cam_id)
        rgb = r.render().copy()
        r.enable_depth_rendering()
        r.update_scene(d, camera=self.cam_id)
        depth = r.render().astype(np.float32)
        r.disable_depth_rendering()
        seg = None
        if segmentation:
            r.enable_segmentation_rendering()
            r.update_scene(d, camera=self.cam_id)
            raw = r.render()
            r.disable_segmentation_rendering()
            is_geom = raw[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM)
            ids = np.clip(raw[..., 0], 0, self.model.ngeom - 1)
            seg = np.where(is_geom & (raw[..., 0] >= 0), self.model.geom_bodyid[ids], -1)
            seg = seg.astype(np.int32)
        # MuJoCo's depth buffer gives distance along the optical axis, i.e. camera-frame z.
        return rgb, depth, seg

    def gl_info(self) -> dict[str, str]:
        """The GL context's vendor, renderer and version strings (e.g. ``llvmpipe`` where Mesa
        renders on the CPU, the GPU's name where its driver does): which one drew the views."""
        from OpenGL import GL

        self.renderer._gl_context.make_current()
        return {k: GL.glGetString(v).decode(errors="replace")
                for k, v in (("vendor", GL.GL_VENDOR), ("renderer", GL.GL_RENDERER),
                             ("version", GL.GL_VERSION))}

    def close(self) -> None:
        """Frees the GL context."""
        self.renderer.close()
