"""Host-side rendering of a scene from a protocol camera (MuJoCo's renderer; EGL/OSMesa)."""

from __future__ import annotations

import copy
import functools

import jax
import mujoco
import numpy as np

from crayon_jax import geometry
from crayon_jax.sim.scene import Scene
from crayon_jax.types import Camera


@functools.cache
def _cam_quat_fn():
    """``geometry.cam_to_mujoco_quat`` compiled once, on the host's CPU device: called per view,
    its ~40 eager JAX ops cost ~10 ms a view on the CPU (more where JAX's default device is a
    GPU), the compiled call a few microseconds."""
    cpu = jax.devices("cpu")[0]
    fn = jax.jit(geometry.cam_to_mujoco_quat)
    # float32 in, as the eager calls got it (Camera poses are float32)
    return lambda pose: np.asarray(fn(jax.device_put(np.asarray(pose, np.float32), cpu)))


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
        # body id of each geom id, and -1 for the background's geom id -1 (the last entry)
        self._body_of_geom = np.append(self.model.geom_bodyid, -1).astype(np.int32)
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
        m.cam_quat[self.cam_id] = _cam_quat_fn()(pose)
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

        Two GL passes over one scene update: the textured colour pass, then one pass in
        MuJoCo's segmentation mode (the mode its depth rendering uses too), whose colour buffer
        holds the geom ids and whose depth buffer the depth. The outputs equal MuJoCo's own
        rgb, depth and segmentation modes (three passes, ``render_all_mujoco_modes``) bit for
        bit (tested).

        Returns:
          rgb ``[H, W, 3]`` uint8, depth ``[H, W]`` float32 (camera-frame z, m; the far plane
          where nothing is hit), seg ``[H, W]`` int32 MuJoCo body id of the geom seen at each
          pixel, -1 for background (``None`` if ``segmentation`` is False).
        """
        rgb, depth, geom = self.render_geoms(qpos, camera, hide_hand, rng)
        return rgb, depth, self.bodies_of(geom) if segmentation else None

    def bodies_of(self, geom: np.ndarray) -> np.ndarray:
        """The MuJoCo body id of each geom id in ``geom`` (any shape, int; -1, the background,
        stays -1): ``render_geoms``' map -> ``render_all``'s, the same shape, int32."""
        return self._body_of_geom[geom]

    def render_geoms(self, qpos: np.ndarray, camera: Camera, hide_hand: bool = True,
                     rng: np.random.Generator | None = None
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``render_all`` with the MuJoCo geom id seen at each pixel ``[H, W]`` int (-1:
        background) in place of its body id (the same two passes)."""
        self._prepare(qpos, camera, hide_hand, rng)
        r = self.renderer
        r.update_scene(self.data, camera=self.cam_id)
        rgb = r.render()
        depth, geom = self._depth_and_geoms()
        return rgb, depth, geom

    def _depth_and_geoms(self) -> tuple[np.ndarray, np.ndarray]:
        """Depth ``[H, W]`` float32 (m) and geom ids ``[H, W]`` int (-1: background) of the
        scene the last ``update_scene`` built, from one segmentation-mode pass."""
        r = self.renderer
        scn, rect, con = r.scene, r._rect, r._mjr_context  # pinned mujoco (render tests)
        h, w = r.height, r.width
        flags = scn.flags.copy()
        ids = np.empty((h, w, 3), np.uint8)
        zbuf = np.empty((h, w), np.float32)
        try:
            scn.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = True
            scn.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = True
            r._gl_context.make_current()
            mujoco.mjr_render(rect, scn, con)
            mujoco.mjr_readPixels(ids, zbuf, rect, con)
        finally:
            np.copyto(scn.flags, flags)
        # colour = segid + 1 (0: background), 8 bits a channel; the GL rows run bottom-up
        segid = (ids[..., 0].astype(np.int32) + (ids[..., 1].astype(np.int32) << 8)
                 + (ids[..., 2].astype(np.int32) << 16))[::-1]
        lut = np.full(scn.ngeom + 1, -1, np.int64)
        geom_type = int(mujoco.mjtObj.mjOBJ_GEOM)
        for g in scn.geoms[:scn.ngeom]:
            if g.segid != -1 and g.objtype == geom_type:
                lut[g.segid + 1] = g.objid
        return self._metric_depth(zbuf[::-1]), lut[segid]

    def _metric_depth(self, zbuf: np.ndarray) -> np.ndarray:
        """Camera-frame z (m) ``[H, W]`` float32 of a reversed-Z depth buffer ``[H, W]`` of the
        perspective protocol camera: the projection of ``glFrustum(near, far)`` undone, in the
        float32 / float64 steps MuJoCo's depth mode takes (so the values equal it exactly)."""
        ext = self.model.stat.extent
        near = np.float32(self.model.vis.map.znear * ext)
        far = np.float32(self.model.vis.map.zfar * ext)
        c = -(far + near) / (far - near)
        d = -(np.float32(2) * far * near) / (far - near)
        c = np.float32(-0.5) * c - np.float32(0.5)  # reversed Z: [-1, 1] -> [1, 0]
        d = np.float32(-0.5) * d
        return (d / (zbuf.astype(np.float64) + c)).astype(np.float32)

    def render_all_mujoco_modes(self, qpos: np.ndarray, camera: Camera,
                                hide_hand: bool = True) -> tuple[np.ndarray, np.ndarray,
                                                                 np.ndarray]:
        """``render_all`` through MuJoCo's public rgb, depth and segmentation modes: three
        passes, three scene updates. The reference the two-pass ``render_all`` is tested and
        timed against (``benchmarks/render_split.py --ab``)."""
        self._prepare(qpos, camera, hide_hand, None)
        r, d = self.renderer, self.data
        r.update_scene(d, camera=self.cam_id)
        rgb = r.render().copy()
        r.enable_depth_rendering()
        r.update_scene(d, camera=self.cam_id)
        depth = r.render().astype(np.float32)
        r.disable_depth_rendering()
        r.enable_segmentation_rendering()
        r.update_scene(d, camera=self.cam_id)
        raw = r.render()
        r.disable_segmentation_rendering()
        is_geom = raw[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM)
        ids = np.clip(raw[..., 0], 0, self.model.ngeom - 1)
        seg = np.where(is_geom & (raw[..., 0] >= 0), self.model.geom_bodyid[ids], -1)
        return rgb, depth, seg.astype(np.int32)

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
