"""Headless MuJoCo rendering of RGB-D camera frames with exact depth.

Two pieces:

- :func:`ensure_headless_gl` picks an OpenGL backend before ``mujoco`` / ``dm_control`` are imported
  (both read ``MUJOCO_GL`` at import time): an explicit ``MUJOCO_GL`` is respected; otherwise EGL is
  used if a probe in a short-lived subprocess can create a context, else OSMesa. The choice is written
  to ``os.environ`` so subprocesses (``SubprocVecEnv`` workers) inherit it without probing again.
- :class:`MujocoCamera` renders one camera of a ``mujoco.MjModel`` / ``mujoco.MjData`` into a
  :class:`~sb3_pointcloud.pointcloud.CameraFrame`: RGB and depth come from **one** ``mjr_render`` pass
  (``mjr_readPixels`` reads both buffers); the optional segmentation needs a second pass.

Exact depth: multisample anti-aliasing averages depth across edges, creating points floating between a
foreground object and the background. The camera therefore sets ``model.vis.quality.offsamples = 0``
before creating its render context (this also changes the model for other renderers, and removes
anti-aliasing from the RGB image: edges are one pixel hard instead of blended). The depth buffer is read
with MuJoCo's reversed-Z map and linearised in float64 with ``znear, zfar = model.vis.map.{znear,zfar} *
model.stat.extent``; pixels where nothing was drawn get ``depth = inf``.

Cost: on a software rasteriser (Mesa llvmpipe), shadows dominate: an 84x84 DMC frame takes 30-45 ms
with MuJoCo's default 4096² shadow map, 5-7 ms with a 1024² map, 3-5 ms with a 256² map (the DMC envs'
default: the same 84x84 image, mean difference < 0.1 / 255), 1.5-2 ms without shadows and ~1 ms without
shadows and reflections (ball_in_cup is slower: its slack string is drawn as 28 capsules).
Shadows and reflections change the RGB image (not the geometry), so they are on by default and can be
turned off per camera (``shadows=False, reflections=False``) where the look does not matter.

GL contexts are created lazily on the first render, so an env can be built in a parent process and
still be safe to fork; each process (``SubprocVecEnv`` worker) gets its own context. Use the
``forkserver`` (SB3's default on Linux) or ``spawn`` start method: ``fork`` works only while the parent
has never rendered (a worker forked from a process holding an EGL context hangs).
"""

from __future__ import annotations

import atexit
import os
import platform
import subprocess
import sys
import time
import weakref
from typing import TYPE_CHECKING, Any

import numpy as np

from sb3_pointcloud.pointcloud.camera import CameraFrame, intrinsics_from_fovy

if TYPE_CHECKING:
    import mujoco

HEADLESS_BACKENDS = ("egl", "osmesa")
# Debian / Ubuntu packages providing each backend's shared libraries.
BACKEND_PACKAGES = {"egl": "libegl1 libegl-mesa0 libgl1-mesa-dri", "osmesa": "libosmesa6"}

_PROBE = """
import os, sys
os.environ["MUJOCO_GL"] = os.environ["PYOPENGL_PLATFORM"] = sys.argv[1]
import mujoco
ctx = mujoco.GLContext(8, 8)
ctx.make_current()
mujoco.MjrContext(mujoco.MjModel.from_xml_string("<mujoco/>"), 150).free()
ctx.free()
"""


def probe_gl_backend(backend: str, timeout: float = 60.0) -> str | None:
    """Try to create a MuJoCo render context with ``backend`` in a subprocess.

    :return: ``None`` on success, else the error output of the attempt.
    """
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    try:
        result = subprocess.run(
            [sys.executable, "-c", _PROBE, backend], env=env, capture_output=True, text=True, timeout=timeout
        )
    except (OSError, subprocess.TimeoutExpired) as error:
        return str(error)
    if result.returncode == 0:
        return None
    return (result.stderr.strip().splitlines() or [f"exit code {result.returncode}"])[-1]


def ensure_headless_gl() -> str:
    """Choose MuJoCo's OpenGL backend (call before ``import mujoco`` / ``dm_control``).

    :return: the backend in ``MUJOCO_GL`` afterwards (``"egl"``, ``"osmesa"``, or the user's choice).
    :raises RuntimeError: if neither EGL nor OSMesa works, naming the packages to install.
    """
    chosen = os.environ.get("MUJOCO_GL", "").strip().lower()
    if chosen or platform.system() != "Linux":
        return chosen
    wanted = os.environ.get("PYOPENGL_PLATFORM", "").strip().lower()
    candidates = (wanted,) if wanted in HEADLESS_BACKENDS else HEADLESS_BACKENDS
    errors = {}
    for backend in candidates:
        error = probe_gl_backend(backend)
        if error is None:
            os.environ["MUJOCO_GL"] = os.environ["PYOPENGL_PLATFORM"] = backend
            return backend
        errors[backend] = error
    details = "; ".join(f"{b}: {e}" for b, e in errors.items())
    install = " ".join(BACKEND_PACKAGES[b] for b in candidates)
    raise RuntimeError(
        "No headless OpenGL backend works for MuJoCo rendering "
        f"({details}). On Debian/Ubuntu install EGL ({BACKEND_PACKAGES['egl']}) or OSMesa "
        f"({BACKEND_PACKAGES['osmesa']}), e.g. `apt-get install -y {install}`, "
        "or set MUJOCO_GL to a backend that works."
    )


_LIVE_CAMERAS: weakref.WeakSet[MujocoCamera] = weakref.WeakSet()


def _close_live_cameras() -> None:
    for camera in list(_LIVE_CAMERAS):
        camera.close()


def _track(camera: MujocoCamera) -> None:
    """Free GL resources at exit, before the GL libraries' own handlers and module teardown.

    atexit runs handlers last-registered first, and MuJoCo's and dm_control's EGL modules register their
    display termination when first used (dm_control: on import). So the hook is moved to the end of the
    queue each time a context is created: it then runs before every termination registered so far. A
    termination registered after the last context (dm_control imported later) is handled by
    :meth:`MujocoCamera.close`, which disarms a context it can no longer free.
    """
    _LIVE_CAMERAS.add(camera)
    atexit.unregister(_close_live_cameras)
    atexit.register(_close_live_cameras)


def _gl_context_class() -> Any:
    """The GL context class of the chosen backend (independent of when ``mujoco`` was imported)."""
    backend = ensure_headless_gl()
    if backend == "egl":
        from mujoco.egl import GLContext
    elif backend == "osmesa":
        from mujoco.osmesa import GLContext
    else:
        from mujoco import GLContext  # type: ignore[no-redef]
    return GLContext


class MujocoCamera:
    """Render one MuJoCo camera into :class:`~sb3_pointcloud.pointcloud.CameraFrame` objects.

    :param model: the ``mujoco.MjModel`` (for dm_control: ``physics.model.ptr``). Its
        ``vis.quality.offsamples`` is set to 0 (no MSAA) so depth is exact.
    :param camera: camera id or name (fixed or tracking cameras of the model; the pose is read from
        ``MjData``), or a ``mujoco.MjvCamera`` of type free or tracking (``lookat``, ``distance``,
        ``azimuth``, ``elevation``; field of view ``model.vis.global_.fovy``; pose from
        ``mjv_updateCamera``), see :class:`~sb3_pointcloud.envs.mujoco_scene.FreeCamera`.
    :param width: image width in pixels.
    :param height: image height in pixels.
    :param segmentation: also render geom ids (``-1`` for background / non-geom objects), a second pass.
    :param shadows: render shadows (RGB only; the most expensive part on software GL).
    :param reflections: render reflective floors (RGB only).
    :param skybox: render the skybox (RGB, but it also gets a finite depth near the far plane, e.g.
        ~150 m in DMC, which a distance clip removes; without it, empty pixels have ``depth = inf``).
    :param shadow_size: shadow-map size (``None``: the model's ``vis.quality.shadowsize``).
    :param max_geom: scene capacity.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        camera: int | str | mujoco.MjvCamera = 0,
        width: int = 84,
        height: int = 84,
        *,
        segmentation: bool = False,
        shadows: bool = True,
        reflections: bool = True,
        skybox: bool = True,
        shadow_size: int | None = None,
        max_geom: int = 2000,
    ):
        ensure_headless_gl()
        import mujoco

        self._mj = mujoco
        self.model = model
        free = isinstance(camera, mujoco.MjvCamera)  # a free / tracking viewer camera, not the model's
        if free:
            self.camera_id = -1
            self._check_free_camera(model, camera)  # type: ignore[arg-type]
        else:
            self.camera_id = (
                camera
                if isinstance(camera, int)
                else mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
            )
            if not 0 <= self.camera_id < model.ncam:
                raise ValueError(f"Camera {camera!r} not found: the model has {model.ncam} cameras")
            if model.cam_projection[self.camera_id] != mujoco.mjtProjection.mjPROJ_PERSPECTIVE:
                raise NotImplementedError("Only perspective cameras are supported")
            if np.any(model.cam_sensorsize[self.camera_id] > 0):
                raise NotImplementedError(
                    "Cameras given by sensorsize / intrinsic are not supported; use fovy"
                )
        if width > model.vis.global_.offwidth or height > model.vis.global_.offheight:
            model.vis.global_.offwidth = max(width, model.vis.global_.offwidth)
            model.vis.global_.offheight = max(height, model.vis.global_.offheight)
        self.width, self.height = width, height
        self.segmentation = segmentation
        self.shadow_size = shadow_size
        if free:
            self.name = "free"
            fovy = float(model.vis.global_.fovy)
        else:
            self.name = (
                mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, self.camera_id)
                or f"camera{self.camera_id}"
            )
            fovy = float(model.cam_fovy[self.camera_id])
        self.intrinsics = intrinsics_from_fovy(fovy, width, height)

        self._scene = mujoco.MjvScene(model, maxgeom=max_geom)
        flags = mujoco.mjtRndFlag
        self._scene.flags[flags.mjRND_SHADOW] = shadows
        self._scene.flags[flags.mjRND_REFLECTION] = reflections
        self._scene.flags[flags.mjRND_SKYBOX] = skybox
        self._option = mujoco.MjvOption()
        self._camera = mujoco.MjvCamera()
        if free:
            for field in ("type", "trackbodyid", "distance", "azimuth", "elevation"):
                setattr(self._camera, field, getattr(camera, field))
            self._camera.lookat[:] = camera.lookat  # type: ignore[union-attr]
        else:
            self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
            self._camera.fixedcamid = self.camera_id
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._rgb = np.empty((height, width, 3), dtype=np.uint8)
        self._depth = np.empty((height, width), dtype=np.float32)
        self._gl: Any = None
        self._context: Any = None
        self.render_seconds = 0.0  # cumulative wall time in render(), for benchmarks
        self.num_renders = 0

    def _ensure_context(self) -> None:
        if self._context is not None:
            self._gl.make_current()
            return
        mj = self._mj
        self.model.vis.quality.offsamples = 0  # no MSAA: exact depth at edges
        if self.shadow_size is not None:
            self.model.vis.quality.shadowsize = self.shadow_size
        self._gl = _gl_context_class()(self.width, self.height)
        _track(self)
        self._gl.make_current()
        self._context = mj.MjrContext(self.model, mj.mjtFontScale.mjFONTSCALE_150)
        mj.mjr_setBuffer(mj.mjtFramebuffer.mjFB_OFFSCREEN, self._context)
        self._context.readDepthMap = mj.mjtDepthMap.mjDEPTH_ZEROFAR  # reversed Z: better precision
        extent = float(self.model.stat.extent)
        self._znear = float(np.float32(self.model.vis.map.znear * extent))
        self._zfar = float(np.float32(self.model.vis.map.zfar * extent))

    @staticmethod
    def _check_free_camera(model: mujoco.MjModel, camera: mujoco.MjvCamera) -> None:
        import mujoco

        kinds = (mujoco.mjtCamera.mjCAMERA_FREE, mujoco.mjtCamera.mjCAMERA_TRACKING)
        if camera.type not in kinds:
            raise ValueError(
                f"An MjvCamera must be of type mjCAMERA_FREE or mjCAMERA_TRACKING, got {camera.type}; "
                "pass a model camera by id or name instead"
            )
        if getattr(camera, "orthographic", False) or getattr(model.vis.global_, "orthographic", False):
            raise NotImplementedError("Only perspective cameras are supported")
        if camera.type == mujoco.mjtCamera.mjCAMERA_TRACKING and not 0 <= camera.trackbodyid < model.nbody:
            raise ValueError(
                f"trackbodyid {camera.trackbodyid} is not a body id (the model has {model.nbody})"
            )
        if not camera.distance > 0:
            raise ValueError(f"A free camera needs distance > 0, got {camera.distance}")

    def cam_to_world(self, data: mujoco.MjData) -> np.ndarray:
        """OpenGL-convention camera pose (x right, y up, looking along -z) from ``data.cam_x*`` (free and
        tracking cameras: from ``mjv_updateCamera``, the pose ``mjr_render`` draws with)."""
        if self.camera_id < 0:
            return self._free_camera_pose(data)
        pose = np.eye(4)
        pose[:3, :3] = np.asarray(data.cam_xmat[self.camera_id]).reshape(3, 3)
        pose[:3, 3] = data.cam_xpos[self.camera_id]
        return pose

    def _free_camera_pose(self, data: mujoco.MjData) -> np.ndarray:
        mj = self._mj
        mj.mjv_updateCamera(self.model, data, self._camera, self._scene)
        gl_camera = mj.mjv_averageCamera(self._scene.camera[0], self._scene.camera[1])  # mono: the mean eye
        forward, up = np.asarray(gl_camera.forward, np.float64), np.asarray(gl_camera.up, np.float64)
        pose = np.eye(4)
        pose[:3, 0], pose[:3, 1], pose[:3, 2] = np.cross(forward, up), up, -forward
        pose[:3, 3] = gl_camera.pos
        return pose

    def _linear_depth(self, buffer: np.ndarray) -> np.ndarray:
        # Invert MuJoCo's reversed-Z perspective map (as mujoco.Renderer does, in float64).
        near, far = self._znear, self._zfar
        z = buffer.astype(np.float64)
        with np.errstate(divide="ignore"):
            depth = (far * near / (far - near)) / (z + near / (far - near))
        depth[z <= 0.0] = np.inf  # nothing drawn there (cleared to the far plane)
        return depth.astype(np.float32)

    def render(self, data: mujoco.MjData) -> CameraFrame:
        """Render the current state of ``data`` (after ``mj_forward`` / ``mj_step``)."""
        start = time.perf_counter()
        mj = self._mj
        self._ensure_context()
        mj.mjv_updateScene(
            self.model, data, self._option, None, self._camera, mj.mjtCatBit.mjCAT_ALL, self._scene
        )
        mj.mjr_render(self._rect, self._scene, self._context)
        mj.mjr_readPixels(self._rgb, self._depth, self._rect, self._context)
        rgb = np.flipud(self._rgb).copy()  # GL rows start at the bottom
        depth = self._linear_depth(np.flipud(self._depth))
        seg = self._render_segmentation() if self.segmentation else None
        self.render_seconds += time.perf_counter() - start
        self.num_renders += 1
        return CameraFrame(rgb, depth, self.intrinsics, self.cam_to_world(data), "opengl", seg, self.name)

    def _render_segmentation(self) -> np.ndarray:
        mj = self._mj
        flags = self._scene.flags
        saved = flags.copy()
        flags[mj.mjtRndFlag.mjRND_SEGMENT] = flags[mj.mjtRndFlag.mjRND_IDCOLOR] = True
        flags[mj.mjtRndFlag.mjRND_SHADOW] = flags[mj.mjtRndFlag.mjRND_REFLECTION] = False
        flags[mj.mjtRndFlag.mjRND_SKYBOX] = False
        try:
            mj.mjr_render(self._rect, self._scene, self._context)
            mj.mjr_readPixels(self._rgb, None, self._rect, self._context)
        finally:
            np.copyto(flags, saved)
        image = np.flipud(self._rgb).astype(np.int64)
        segid = image[..., 0] + (image[..., 1] << 8) + (image[..., 2] << 16)  # 0 = background
        lookup = np.full(self._scene.ngeom + 1, -1, dtype=np.int32)
        for geom in self._scene.geoms[: self._scene.ngeom]:
            if geom.segid >= 0 and geom.objtype == mj.mjtObj.mjOBJ_GEOM:
                lookup[geom.segid + 1] = geom.objid
        return lookup[np.clip(segid, 0, self._scene.ngeom)]

    def close(self) -> None:
        """Free the GL resources (also done on garbage collection)."""
        if getattr(self, "_context", None) is not None:  # also when __init__ failed
            try:
                self._gl.make_current()
                self._context.free()
                self._gl.free()
            except Exception:  # interpreter shutdown: the GL display may already be terminated
                _disarm(self._gl)
            self._context = self._gl = None

    def __del__(self) -> None:
        self.close()


def _disarm(gl_context: Any) -> None:
    """Make a GL context that can no longer be freed (its display is gone) skip its own ``free`` in
    ``__del__``, which would print "Exception ignored in GLContext.__del__" at exit."""
    if getattr(gl_context, "_context", None) is not None:  # mujoco.egl and mujoco.osmesa keep it there
        gl_context._context = None
