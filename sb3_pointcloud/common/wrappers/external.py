"""Point clouds from any simulator or sensor: the front door for observations someone else renders.

- :class:`DepthToPointCloud`: the env's observation (or Dict keys of it) holds depth images, with optional
  RGB and label images; each camera's intrinsics and pose are given as arrays or read from the env every
  step (moving cameras). The depth is lifted exactly as the built-in envs' (:mod:`sb3_pointcloud.pointcloud
  .camera`), then the package's processor clips, groups, samples and pads it to the fixed-size
  :class:`~sb3_pointcloud.pointcloud.PointCloudBox`.
- :class:`RawPointCloud`: the env already returns points, an ``(M_t, C)`` array whose ``M_t`` varies from step
  to step, a gymnasium ``Sequence`` or ``Graph`` observation, a Dict key holding either, or ManiSkill3's
  native ``obs_mode="pointcloud"`` dict. Channels are named; a label channel feeds the groups.

Both are :class:`~sb3_pointcloud.common.wrappers.PointCloudObservation` s: the other Dict entries of the
observation pass through as ``"state"``, :class:`~sb3_pointcloud.common.wrappers.PointCloudFrameStack`
stacks their frames, and ``info["point_cloud"]`` reports the counts. An empty cloud, NaN coordinates or a
wrong channel count raise a ``ValueError`` that names the step, never a silent zero-filled frame.

Paper: "On the Efficacy of 3D Point Cloud Reinforcement Learning", https://arxiv.org/abs/2306.06799
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_pointcloud.common.wrappers.pointcloud import PointCloudObservation
from sb3_pointcloud.pointcloud.camera import CameraFrame, Convention, DepthLifter
from sb3_pointcloud.pointcloud.processing import (
    GroupSampler,
    PointCloudProcessor,
    ProcessedCloud,
    SegmentationGroups,
    points_cloud,
)

#: Depth image conventions: metric z-depth, Euclidean distance along the pixel's ray, or an OpenGL depth
#: buffer in [0, 1] (non-linear, needs the projection's near and far planes)
DEPTH_CONVENTIONS = ("z", "ray", "opengl_buffer")
#: ``world_up="y"`` worlds are turned into the package's z-up world (x stays, y-up becomes z-up)
_Y_UP_TO_Z_UP = np.array([[1.0, 0, 0, 0], [0, 0, -1.0, 0], [0, 1.0, 0, 0], [0, 0, 0, 1.0]])

Matrix = np.ndarray | Sequence[Sequence[float]] | Callable[[gym.Env], Any]


@dataclass(frozen=True)
class DepthCamera:
    """How to read one camera out of an observation.

    :param intrinsics: ``(3, 3)`` pinhole matrix ``K`` (pixel centres at ``col + 0.5``, see
        :mod:`sb3_pointcloud.pointcloud.camera`), or a callable ``f(env) -> K`` called every step.
    :param cam_to_world: ``(4, 4)`` pose of the camera frame of ``convention`` in the world, or a callable
        ``f(env) -> pose`` called every step (a moving or tracking camera).
    :param depth_key: Dict key of the depth image, ``(H, W)`` or ``(H, W, 1)``; ``None``: the observation
        itself is the depth image.
    :param rgb_key: Dict key of an ``(H, W, 3)`` colour image (uint8, or floats in [0, 1]); ``None``: black.
    :param label_key: Dict key of an ``(H, W)`` integer segmentation / label image (the processor's
        ``SegmentationGroups`` turn labels into groups).
    :param depth: ``"z"`` (metric depth along the optical axis), ``"ray"`` (Euclidean distance from the
        camera centre along the pixel's ray) or ``"opengl_buffer"`` (the non-linear [0, 1] depth buffer;
        1 is the far plane: no return).
    :param near: the projection's near plane, metres (``"opengl_buffer"`` only).
    :param far: the projection's far plane, metres (``"opengl_buffer"`` only).
    :param depth_scale: metres per depth unit (``0.001`` for a millimetre uint16 image).
    :param convention: camera axes: ``"opencv"`` (looks along +z, y down; most sensors) or ``"opengl"``
        (along -z, y up; PyBullet, see :func:`opengl_camera`).
    :param world_up: the world axis that points up, ``"z"`` or ``"y"``; a y-up world is turned to the
        package's z-up one (ground removal, augmentations and the DMC frames assume z up).
    :param nan_is_no_return: treat NaN depths as "no return" (ROS float images); otherwise a NaN depth raises.
        Zero, negative and infinite depths always mean no return.
    :param name: camera name, for messages.
    """

    intrinsics: Matrix
    cam_to_world: Matrix
    depth_key: str | None = "depth"
    rgb_key: str | None = None
    label_key: str | None = None
    depth: str = "z"
    near: float | None = None
    far: float | None = None
    depth_scale: float = 1.0
    convention: Convention = "opencv"
    world_up: str = "z"
    nan_is_no_return: bool = False
    name: str = "camera"

    def __post_init__(self) -> None:
        if self.depth not in DEPTH_CONVENTIONS:
            raise ValueError(f"depth must be one of {DEPTH_CONVENTIONS}, got {self.depth!r}")
        if self.depth == "opengl_buffer" and not (self.near and self.far and 0 < self.near < self.far):
            raise ValueError(
                f"depth='opengl_buffer' needs 0 < near < far, got near={self.near}, far={self.far}"
            )
        if self.world_up not in ("z", "y"):
            raise ValueError(f"world_up must be 'z' or 'y', got {self.world_up!r}")
        if self.depth_scale <= 0:
            raise ValueError(f"depth_scale must be positive, got {self.depth_scale}")

    def matrices(self, env: gym.Env) -> tuple[np.ndarray, np.ndarray]:
        """This step's intrinsics and z-up camera-to-world pose."""
        k = np.asarray(self.intrinsics(env) if callable(self.intrinsics) else self.intrinsics, np.float64)
        pose = np.asarray(
            self.cam_to_world(env) if callable(self.cam_to_world) else self.cam_to_world, np.float64
        )
        if k.shape != (3, 3) or pose.shape != (4, 4):
            raise ValueError(
                f"camera {self.name!r}: intrinsics must be 3x3 and cam_to_world 4x4, "
                f"got {k.shape} and {pose.shape}"
            )
        if not (np.isfinite(k).all() and np.isfinite(pose).all()):
            raise ValueError(f"camera {self.name!r}: non-finite camera matrices")
        return k, _Y_UP_TO_Z_UP @ pose if self.world_up == "y" else pose

    def z_depth(self, raw: Any, intrinsics: np.ndarray, rays: DepthLifter, where: str) -> np.ndarray:
        """The metric depth along the optical axis, ``(H, W)``: no return is ``inf``."""
        depth = np.asarray(raw, dtype=np.float64)
        if depth.ndim == 3 and depth.shape[2] == 1:
            depth = depth[..., 0]
        if depth.ndim != 2:
            raise ValueError(
                f"{where}: depth image {self.name!r} must be (H, W) or (H, W, 1), got {depth.shape}"
            )
        nan = np.isnan(depth)
        if nan.any() and not self.nan_is_no_return:
            raise ValueError(
                f"{where}: depth image {self.name!r} holds {int(nan.sum())} NaN pixels; pass "
                "DepthCamera(nan_is_no_return=True) if the sensor marks no return with NaN"
            )
        depth = np.where(nan, np.inf, depth * self.depth_scale)
        if self.depth == "ray":  # distance along the ray -> along the optical axis (rays have unit z)
            norms = np.linalg.norm(rays.rays(intrinsics, *depth.shape), axis=1).reshape(depth.shape)
            depth = depth / norms
        elif self.depth == "opengl_buffer":
            assert self.near is not None and self.far is not None
            n, f = self.near, self.far
            buffer = depth / self.depth_scale
            with np.errstate(divide="ignore"):
                depth = np.where(buffer >= 1.0, np.inf, n * f / (f - buffer * (f - n)))
        return depth


#: Where PyBullet's TinyRenderer (``renderer=p.ER_TINY_RENDERER``, its CPU renderer) samples a pixel, from the
#: pixel's centre, in pixels ``(du, dv)``: at integer coordinates of a bottom-up raster, i.e. ``u = col``,
#: ``v = row + 1`` (measured: with it PyBullet's plane lifts to z = 0 within 0.01 mm, without it to 7 mm)
TINY_RENDERER_OFFSET = (-0.5, 0.5)


def opengl_camera(
    view_matrix: Sequence[float],
    projection_matrix: Sequence[float],
    width: int,
    height: int,
    sample_offset: tuple[float, float] = (0.0, 0.0),
) -> dict[str, Any]:
    """:class:`DepthCamera` keyword arguments of an OpenGL camera given by its 4x4 view and projection
    matrices as 16 column-major floats (PyBullet's ``computeViewMatrix`` / ``computeProjectionMatrixFOV``,
    whose ``getCameraImage`` depth is the OpenGL depth buffer): ``intrinsics``, ``cam_to_world``,
    ``convention="opengl"``, ``depth="opengl_buffer"`` and the projection's ``near`` / ``far``.

    The view matrix maps world to eye coordinates (camera looking along -z, y up), so the pose is its
    inverse. With ``x_ndc = P00 x / -z - P02`` and row 0 at the top: ``fx = P00 W / 2``,
    ``cx = W (1 - P02) / 2``, ``fy = P11 H / 2``, ``cy = H (1 + P12) / 2``; ``P22 = -(f + n) / (f - n)`` and
    ``P23 = -2 f n / (f - n)`` give ``n = P23 / (P22 - 1)``, ``f = P23 / (P22 + 1)``.

    ``sample_offset``: where the renderer samples pixel ``(row, col)``, from its centre ``(col + 0.5,
    row + 0.5)``, in pixels; GPU rasterisers sample the centre, PyBullet's TinyRenderer
    :data:`TINY_RENDERER_OFFSET`.
    """
    view = np.asarray(view_matrix, dtype=np.float64).reshape(4, 4, order="F")
    proj = np.asarray(projection_matrix, dtype=np.float64).reshape(4, 4, order="F")
    if proj[3, 2] != -1.0 or proj[3, 3] != 0.0:
        raise ValueError("opengl_camera needs a perspective projection matrix (last row 0, 0, -1, 0)")
    intrinsics = np.array(
        [
            [proj[0, 0] * width / 2, 0.0, width * (1 - proj[0, 2]) / 2 - sample_offset[0]],
            [0.0, proj[1, 1] * height / 2, height * (1 + proj[1, 2]) / 2 - sample_offset[1]],
            [0.0, 0.0, 1.0],
        ]
    )
    near, far = proj[2, 3] / (proj[2, 2] - 1.0), proj[2, 3] / (proj[2, 2] + 1.0)
    return dict(
        intrinsics=intrinsics,
        cam_to_world=np.linalg.inv(view),
        convention="opengl",
        depth="opengl_buffer",
        near=float(near),
        far=float(far),
    )


def _colours(raw: Any, shape: tuple[int, int], where: str) -> np.ndarray:
    if raw is None:
        return np.zeros((*shape, 3), np.uint8)
    rgb = np.asarray(raw)
    if rgb.shape[:2] != shape or rgb.ndim != 3 or rgb.shape[2] < 3:
        raise ValueError(f"{where}: colour image must be {(*shape, 3)} to match the depth, got {rgb.shape}")
    rgb = rgb[..., :3]
    if rgb.dtype == np.uint8:
        return rgb
    return (np.clip(rgb.astype(np.float64), 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


class _StepCounter(gym.Wrapper):
    """Counts steps (for error messages) and keeps the last raw observation; its own observation is what
    passes through as ``"state"`` (the Dict entries the front door does not read), or an empty Box."""

    def __init__(self, env: gym.Env, consumed: Sequence[str]):
        super().__init__(env)
        space = env.observation_space
        self.consumed = set(consumed)
        subspaces = dict(space.spaces) if isinstance(space, spaces.Dict) else {}
        self.rest_keys = [k for k in subspaces if k not in self.consumed]
        self.observation_space = (
            spaces.Dict({k: subspaces[k] for k in self.rest_keys})
            if self.rest_keys
            else spaces.Box(0, 1, (0,))
        )
        self.raw: Any = None
        self.episode, self.t = 0, 0

    @property
    def spec(self) -> Any:  # type: ignore[override]
        """The wrapped env's spec: the front door that made this counter rebuilds it (no spec entry here)."""
        return self.env.spec

    @property
    def where(self) -> str:
        return f"{type(self.env).__name__} episode {self.episode} step {self.t}"

    def _rest(self, obs: Any) -> Any:
        self.raw = obs
        return {k: obs[k] for k in self.rest_keys} if self.rest_keys else np.zeros(0, np.float32)

    def reset(self, **kwargs: Any):
        obs, info = self.env.reset(**kwargs)
        self.episode, self.t = self.episode + 1, 0
        return self._rest(obs), info

    def step(self, action: Any):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.t += 1
        return self._rest(obs), reward, terminated, truncated, info


def _default_processor(num_points: int, label_groups: Mapping[int, str] | None) -> PointCloudProcessor:
    if label_groups:
        groups = sorted(set(label_groups.values()))
        share = [num_points // len(groups) + (i < num_points % len(groups)) for i in range(len(groups))]
        return PointCloudProcessor(
            GroupSampler(dict(zip(groups, share, strict=True))),
            steps=[SegmentationGroups(dict(label_groups), default="other")],
        )
    return PointCloudProcessor(GroupSampler({"agent": num_points}))


class _FrontDoor(PointCloudObservation):
    """Shared by the two wrappers: the inner :class:`_StepCounter`, the state of the other Dict entries and
    the error on an empty cloud."""

    counter: _StepCounter

    def __init__(self, counter: _StepCounter, processor: PointCloudProcessor, include_state: bool | None):
        self.counter = counter
        with_state = bool(counter.rest_keys) if include_state is None else include_state
        if with_state and not counter.rest_keys:
            raise ValueError(
                "include_state=True, but the observation has no other Dict entries to pass through"
            )
        super().__init__(counter, processor, include_state=with_state)

    def _frame_source(self, env: gym.Env) -> Any:
        return None  # the frames come from the observation, not from render_camera_frames()

    def _checked(self, cloud: ProcessedCloud) -> ProcessedCloud:
        if cloud.empty:
            raise ValueError(
                f"{type(self).__name__}: {self.counter.where}: the cloud is empty after the processor's "
                f"steps (points before sampling: {cloud.counts}, invalid depths: {cloud.num_invalid})"
            )
        return cloud


class DepthToPointCloud(_FrontDoor):
    """Depth images in the observation, with camera matrices, to the package's fixed-size point cloud.

    .. code-block:: python

        camera = DepthCamera(intrinsics=K, cam_to_world=lambda env: env.unwrapped.camera_pose(),
                             depth_key="depth", rgb_key="rgb", depth="z")
        env = PointCloudFrameStack(DepthToPointCloud(env, camera, num_points=512), 3)

    :param env: an env whose observation is a depth image (``DepthCamera(depth_key=None)``) or a Dict
        holding the cameras' images.
    :param cameras: one :class:`DepthCamera` or several (their points are merged, as the built-in envs'
        cameras).
    :param processor: the post-processing (``None``: uniform sampling of ``num_points`` points, grouped by
        ``label_groups`` if given).
    :param num_points: points of the default processor.
    :param label_groups: ``{label: group name}`` for the default processor (other labels: ``"other"``).
    :param include_state: pass the observation's other Dict entries as ``"state"`` (``None``: if it has any).
    """

    def __init__(
        self,
        env: gym.Env,
        cameras: DepthCamera | Sequence[DepthCamera],
        processor: PointCloudProcessor | None = None,
        num_points: int = 512,
        label_groups: Mapping[int, str] | None = None,
        include_state: bool | None = None,
    ):
        self.cameras = [cameras] if isinstance(cameras, DepthCamera) else list(cameras)
        if not self.cameras:
            raise ValueError("DepthToPointCloud needs at least one DepthCamera")
        space = env.observation_space
        keys = [k for c in self.cameras for k in (c.depth_key, c.rgb_key, c.label_key) if k is not None]
        if isinstance(space, spaces.Dict):
            missing = [k for k in keys if k not in space.spaces] + [
                c.name for c in self.cameras if c.depth_key is None
            ]
            if missing:
                raise ValueError(
                    f"DepthToPointCloud: keys {missing} are not in the observation space "
                    f"{list(space.spaces)} (depth_key=None means the observation itself is the depth image)"
                )
        elif len(self.cameras) != 1 or self.cameras[0].depth_key is not None or keys:
            raise ValueError(
                f"DepthToPointCloud: a {type(space).__name__} observation is one depth image: pass one "
                "DepthCamera(depth_key=None) without rgb / label keys"
            )
        self._lifter = DepthLifter()  # for the rays of depth="ray"
        counter = _StepCounter(env, keys)
        processor = processor or _default_processor(num_points, label_groups)
        gym.utils.RecordConstructorArgs.__init__(
            self, cameras=cameras, processor=processor, include_state=include_state
        )
        super().__init__(counter, processor, include_state)

    def camera_frames(self) -> list[CameraFrame]:
        """This step's camera frames, built from the last observation and the cameras' matrices."""
        obs, where = self.counter.raw, self.counter.where
        frames = []
        for camera in self.cameras:
            intrinsics, pose = camera.matrices(self.counter.env)
            raw = obs if camera.depth_key is None else obs[camera.depth_key]
            depth = camera.z_depth(raw, intrinsics, self._lifter, where)
            rgb = _colours(None if camera.rgb_key is None else obs[camera.rgb_key], depth.shape, where)
            label = None if camera.label_key is None else np.asarray(obs[camera.label_key])
            if label is not None and label.ndim == 3 and label.shape[2] == 1:
                label = label[..., 0]
            try:
                frame = CameraFrame(rgb, depth, intrinsics, pose, camera.convention, label, camera.name)
            except ValueError as error:
                raise ValueError(f"{where}: camera {camera.name!r}: {error}") from None
            frames.append(frame)
        return frames

    def _points(self, info: dict) -> np.ndarray:
        return self._checked(self._process(self.camera_frames(), info)).points


#: the entries of a ManiSkill3 observation that RawPointCloud passes through as state
MANISKILL_STATE_KEYS = ("agent", "extra")
#: channel names RawPointCloud understands (others, e.g. "intensity" or "_", are read and dropped)
XYZ_CHANNELS, RGB_CHANNELS, LABEL_CHANNEL = ("x", "y", "z"), ("r", "g", "b"), "label"


class RawPointCloud(_FrontDoor):
    """An env that already returns points, to the package's fixed-size point cloud.

    Accepted observations (at ``key`` of a Dict observation, or the observation itself):

    - an ``(M_t, C)`` array, ``M_t`` free to change every step (declare a ``Sequence`` space, or any
      ``Box`` whose last axis is ``C``);
    - a gymnasium ``Sequence`` of ``(C,)`` points (stacked or not) or a ``Graph`` (its ``nodes``);
    - ManiSkill3's native ``obs_mode="pointcloud"`` dict (``{"xyzw", "rgb", "segmentation"}``, batch of one
      or none, numpy or torch; points with ``w = 0`` are dropped): ``channels`` is then ignored,
      ``"segmentation"`` is the label and ``key`` defaults to ``"pointcloud"``. The other entries
      (``"agent"``, ``"extra"``) pass through as state.

    :param env: the env.
    :param channels: the name of every column of the ``(M, C)`` points: ``x y z`` are required; ``r g b``
        (floats in [0, 1], or [0, 255] with ``rgb_scale=1/255``) and ``label`` (integer ids) are read;
        any other name is dropped.
    :param key: the Dict key of the points (``None``: the observation itself, or ``"pointcloud"`` for a
        ManiSkill3 dict).
    :param processor: the post-processing (``None``: uniform sampling of ``num_points``, grouped by
        ``label_groups`` if given).
    :param num_points: points of the default processor.
    :param label_groups: ``{label: group name}`` for the default processor (other labels: ``"other"``).
    :param rgb_scale: factor that brings the colour channels to [0, 1].
    :param sensor_position: the sensor's centre in the world (for ``DistanceClip`` and ``"camera_xy"``).
    :param include_state: pass the observation's other Dict entries as ``"state"`` (``None``: if it has any).
    """

    def __init__(
        self,
        env: gym.Env,
        channels: Sequence[str] = XYZ_CHANNELS,
        key: str | None = None,
        processor: PointCloudProcessor | None = None,
        num_points: int = 512,
        label_groups: Mapping[int, str] | None = None,
        rgb_scale: float = 1.0,
        sensor_position: Sequence[float] = (0.0, 0.0, 0.0),
        include_state: bool | None = None,
    ):
        self.channels = tuple(channels)
        space = env.observation_space
        if key is None and isinstance(space, spaces.Dict) and "pointcloud" in space.spaces:
            key = "pointcloud"  # ManiSkill3's native point-cloud observation
        self.key = key
        if key is not None and not (isinstance(space, spaces.Dict) and key in space.spaces):
            raise ValueError(f"RawPointCloud: key {key!r} is not in the observation space {space}")
        subspaces = dict(space.spaces) if isinstance(space, spaces.Dict) else {}
        self.maniskill = key is not None and _is_maniskill_space(subspaces[key])
        if not self.maniskill:
            missing = [c for c in XYZ_CHANNELS if c not in self.channels]
            if missing:
                raise ValueError(f"RawPointCloud: channels {self.channels} lack {missing}")
            named = [c for c in self.channels if c != "_"]
            if len(set(named)) != len(named):
                raise ValueError(f"RawPointCloud: repeated channel names in {self.channels}")
        self.rgb_scale = rgb_scale
        self.sensor_position = tuple(float(v) for v in sensor_position)
        consumed = [key] if key is not None else []
        if self.maniskill:  # the camera parameters and images are not state: only "agent" and "extra" are
            consumed = [k for k in subspaces if k not in MANISKILL_STATE_KEYS]
        counter = _StepCounter(env, consumed)
        processor = processor or _default_processor(num_points, label_groups)
        gym.utils.RecordConstructorArgs.__init__(
            self, channels=channels, key=key, processor=processor, include_state=include_state
        )
        super().__init__(counter, processor, include_state)

    def read_points(self) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """``(xyz, rgb, label)`` of the last observation, checked: finite coordinates, declared channels."""
        obs, where = self.counter.raw, self.counter.where
        raw = obs if self.key is None else obs[self.key]
        if self.maniskill:
            return _maniskill_points(raw, where)
        points = _as_rows(raw, len(self.channels), where)
        column = {name: i for i, name in enumerate(self.channels)}
        xyz = points[:, [column[c] for c in XYZ_CHANNELS]].astype(np.float32)
        if not np.isfinite(xyz).all():
            bad = int((~np.isfinite(xyz)).any(axis=1).sum())
            raise ValueError(f"RawPointCloud: {where}: {bad} of {len(xyz)} points have NaN / inf coordinates")
        rgb = None
        if all(c in column for c in RGB_CHANNELS):
            rgb = np.clip(points[:, [column[c] for c in RGB_CHANNELS]] * self.rgb_scale, 0.0, 1.0)
        label = points[:, column[LABEL_CHANNEL]].astype(np.int64) if LABEL_CHANNEL in column else None
        return xyz, rgb, label

    def _points(self, info: dict) -> np.ndarray:
        xyz, rgb, label = self.read_points()
        if len(xyz) == 0:
            raise ValueError(f"RawPointCloud: {self.counter.where}: the observation holds no point")
        assert self._rng is not None
        cloud = self.processor.process_points(points_cloud(xyz, rgb, label, self.sensor_position), self._rng)
        return self._checked(self._record(cloud, info)).points


def _as_rows(raw: Any, num_channels: int, where: str) -> np.ndarray:
    """``(M, C)`` float64 rows of an array, a ``Sequence`` sample (tuple of points) or a ``Graph`` sample."""
    if isinstance(raw, spaces.GraphInstance):
        raw = raw.nodes
    if isinstance(raw, tuple | list):
        raw = np.stack([np.asarray(p) for p in raw]) if len(raw) else np.zeros((0, num_channels))
    points = np.asarray(_numpy(raw), dtype=np.float64)
    if points.ndim == 1 and points.size == 0:
        points = points.reshape(0, num_channels)
    if points.ndim != 2 or points.shape[1] != num_channels:
        raise ValueError(
            f"RawPointCloud: {where}: points of shape {points.shape}, expected (M, {num_channels}) for the "
            f"{num_channels} declared channels"
        )
    return points


def _numpy(value: Any) -> Any:
    """numpy view of a numpy array or a (CPU / CUDA) torch tensor."""
    if hasattr(value, "detach"):
        return value.detach().cpu().numpy()
    return value


def _is_maniskill_space(space: spaces.Space) -> bool:
    return isinstance(space, spaces.Dict) and "xyzw" in space.spaces


def _maniskill_points(
    raw: Mapping[str, Any], where: str
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """``(xyz, rgb, label)`` of a ManiSkill3 point-cloud dict (batch of one or none), valid points only."""
    xyzw = np.asarray(_numpy(raw["xyzw"]), dtype=np.float64)
    if xyzw.ndim == 3:
        if xyzw.shape[0] != 1:
            raise ValueError(
                f"RawPointCloud: {where}: a batch of {xyzw.shape[0]} ManiSkill envs; wrap one env"
            )
        xyzw = xyzw[0]
    keep = xyzw[:, 3] > 0
    xyz = xyzw[keep, :3].astype(np.float32)
    if not np.isfinite(xyz).all():
        raise ValueError(f"RawPointCloud: {where}: NaN / inf coordinates in the ManiSkill point cloud")

    def column(name: str) -> np.ndarray | None:
        if name not in raw:
            return None
        value = np.asarray(_numpy(raw[name]))
        value = value[0] if value.ndim == 3 else value
        return value[keep]

    rgb = column("rgb")
    seg = column("segmentation")
    return (
        xyz,
        None if rgb is None else rgb[:, :3].astype(np.float32) / (255.0 if rgb.dtype == np.uint8 else 1.0),
        None if seg is None else seg.reshape(len(xyz), -1)[:, 0].astype(np.int64),
    )
