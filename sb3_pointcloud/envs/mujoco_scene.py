"""Any MuJoCo scene as a point-cloud env: cameras, segmentation groups by name, and the wrapper.

A MuJoCo env needs nothing of its own to become a point-cloud env: :class:`MujocoCameraFrames` gives it
the ``render_camera_frames()`` method that
:class:`~sb3_pointcloud.common.wrappers.PointCloudObservation` calls, by rendering the env's ``MjModel`` /
``MjData`` with :class:`~sb3_pointcloud.envs.rendering.MujocoCamera` (one pass, no MSAA, exact depth).
It recognises Gymnasium's ``MujocoEnv`` (``unwrapped.model`` / ``unwrapped.data``, e.g.
``HalfCheetah-v5``), dm_control envs (``unwrapped.physics``, e.g.
:class:`~sb3_pointcloud.envs.dmc.DMCEnv`) and any env with those attributes.

Cameras (:data:`CameraSpec`) are the model's own, by name or id (fixed, or tracking ones such as
Gymnasium's ``"track"``, whose pose is read from ``MjData`` every step), or viewer cameras placed by
:class:`FreeCamera` (``lookat``, ``distance``, ``azimuth``, ``elevation``, optionally following a body).
Several cameras are fused in world coordinates (:mod:`sb3_pointcloud.pointcloud.fusion`).

Segmentation: each frame carries the geom id of every pixel (``-1``: nothing / not a geom), so groups can be
named by geom or body (:func:`segmentation_groups`); :func:`ground_geoms` finds the floor (upward-facing
planes and height fields). The skybox is not drawn by default: it would get a finite depth near the far plane.

The one-call factory over these pieces is :func:`~sb3_pointcloud.envs.pointcloud_env.make_pointcloud_env`.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Union

import gymnasium as gym
import numpy as np

from sb3_pointcloud.envs.obs_modes import (
    frame_to_image,
    image_space,
    wrap_observation,
)
from sb3_pointcloud.envs.rendering import MujocoCamera
from sb3_pointcloud.pointcloud.camera import CameraFrame
from sb3_pointcloud.pointcloud.processing import (
    DistanceClip,
    GroupSampler,
    PointCloudProcessor,
    SegmentationGroups,
)

if TYPE_CHECKING:
    import mujoco

DEFAULT_MAX_DISTANCE = 10.0  # metres, as on DMC (paper, Appendix A.1.4)
DEFAULT_NUM_POINTS = 256
GROUND_GROUP, AGENT_GROUP = "ground", "agent"


@dataclass(frozen=True)
class FreeCamera:
    """A MuJoCo viewer ("free") camera, placed like Gymnasium's ``default_camera_config``.

    The camera looks at ``lookat`` from ``distance`` metres, at ``azimuth`` degrees around the world z axis
    (90: looking along +y) and ``elevation`` degrees (negative: from above). With ``track_body`` it is
    MuJoCo's tracking camera: ``lookat`` is then that body's subtree centre of mass at every step, and the
    given ``lookat`` is unused. The field of view is the model's ``visual/global/fovy``.

    :param lookat: point looked at, world coordinates.
    :param distance: metres from ``lookat``.
    :param azimuth: degrees.
    :param elevation: degrees.
    :param track_body: name of a body to follow, or ``None``.
    """

    lookat: tuple[float, float, float] = (0.0, 0.0, 0.0)
    distance: float = 3.0
    azimuth: float = 90.0
    elevation: float = -45.0
    track_body: str | None = None

    def __post_init__(self) -> None:
        if np.shape(self.lookat) != (3,) or not np.all(np.isfinite(self.lookat)):
            raise ValueError(f"FreeCamera lookat must be 3 finite numbers, got {self.lookat}")
        object.__setattr__(self, "lookat", tuple(float(v) for v in self.lookat))  # lists, arrays -> tuple
        if not (np.isfinite(self.distance) and self.distance > 0):
            raise ValueError(f"FreeCamera distance must be positive, got {self.distance}")
        if not (np.isfinite(self.azimuth) and np.isfinite(self.elevation)):
            raise ValueError(
                f"FreeCamera azimuth / elevation must be finite, got {self.azimuth}, {self.elevation}"
            )

    def to_mjv(self, model: mujoco.MjModel) -> mujoco.MjvCamera:
        """The ``mujoco.MjvCamera`` of this placement in ``model``."""
        import mujoco

        camera = mujoco.MjvCamera()
        camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        camera.lookat[:] = self.lookat
        camera.distance, camera.azimuth, camera.elevation = self.distance, self.azimuth, self.elevation
        if self.track_body is not None:
            camera.type = mujoco.mjtCamera.mjCAMERA_TRACKING
            camera.trackbodyid = _object_id(model, "body", self.track_body)
        return camera

    @classmethod
    def default(cls, model: mujoco.MjModel) -> FreeCamera:
        """MuJoCo's default free camera of ``model`` (``mjv_defaultFreeCamera``: the whole scene)."""
        import mujoco

        camera = mujoco.MjvCamera()
        mujoco.mjv_defaultFreeCamera(model, camera)
        lookat = tuple(float(v) for v in camera.lookat)
        return cls(lookat, float(camera.distance), float(camera.azimuth), float(camera.elevation))  # type: ignore[arg-type]


#: A camera of a MuJoCo scene: a model camera's name or id, a :class:`FreeCamera`, or the keyword
#: arguments of one as a dict (``{"distance": 4, "elevation": -20}``).
CameraSpec = Union[str, int, FreeCamera, Mapping[str, Any]]  # noqa: UP007 (a runtime alias for py3.10)

_OBJ_TYPES = {"body": "mjOBJ_BODY", "geom": "mjOBJ_GEOM", "camera": "mjOBJ_CAMERA"}


def object_names(model: mujoco.MjModel, kind: str) -> list[str]:
    """Names of the model's bodies, geoms or cameras (``kind``), unnamed ones left out."""
    import mujoco

    count = {"body": model.nbody, "geom": model.ngeom, "camera": model.ncam}[kind]
    obj = getattr(mujoco.mjtObj, _OBJ_TYPES[kind])
    return [name for i in range(count) if (name := mujoco.mj_id2name(model, obj, i))]


def _object_id(model: mujoco.MjModel, kind: str, name: str) -> int:
    import mujoco

    index = mujoco.mj_name2id(model, getattr(mujoco.mjtObj, _OBJ_TYPES[kind]), name)
    if index < 0:
        raise ValueError(f"Unknown {kind} {name!r}; the model's {kind}s are {object_names(model, kind)}")
    return index


def camera_names(model: mujoco.MjModel) -> list[str]:
    """Names of the model's cameras (unnamed ones are still usable by id)."""
    return object_names(model, "camera")


def resolve_camera(model: mujoco.MjModel, spec: CameraSpec) -> int | mujoco.MjvCamera:
    """A :data:`CameraSpec` as what :class:`~sb3_pointcloud.envs.rendering.MujocoCamera` takes.

    :raises ValueError: for an unknown camera name or an id out of range, listing the model's cameras.
    """
    if isinstance(spec, Mapping):
        fields = ("lookat", "distance", "azimuth", "elevation", "track_body")
        unknown = sorted(set(spec) - set(fields))
        if unknown:
            raise ValueError(f"Unknown FreeCamera fields {unknown} in {dict(spec)}; its fields are {fields}")
        spec = FreeCamera(**spec)
    if isinstance(spec, FreeCamera):
        return spec.to_mjv(model)
    if isinstance(spec, bool) or not isinstance(spec, int | str):
        raise ValueError(f"A camera is a name, an id or a FreeCamera, got {spec!r}")
    if isinstance(spec, str):
        return _object_id(model, "camera", spec)
    if not 0 <= spec < model.ncam:
        raise ValueError(
            f"Camera id {spec} out of range: the model has {model.ncam} cameras {camera_names(model)}; "
            "use a FreeCamera to add a view"
        )
    return spec


def default_cameras(model: mujoco.MjModel) -> list[CameraSpec]:
    """``["track"]`` where the model has that camera (Gymnasium's locomotion envs), else its camera 0,
    else MuJoCo's default free camera over the whole scene."""
    names = camera_names(model)
    if "track" in names:
        return ["track"]
    return [0] if model.ncam else [FreeCamera.default(model)]


def camera_list(cameras: Sequence[CameraSpec] | None, default: Sequence[CameraSpec]) -> list[CameraSpec]:
    """``cameras`` as a non-empty list (``None``: ``default``).

    :raises ValueError: for a single camera not in a list, or an empty list.
    """
    if cameras is None:
        cameras = default
    if isinstance(cameras, str | int | FreeCamera | Mapping) or len(cameras) == 0:
        raise ValueError(f"cameras must be a non-empty list of cameras, e.g. ['track'], got {cameras!r}")
    return list(cameras)


def is_tracking(model: mujoco.MjModel, spec: CameraSpec) -> bool:
    """Whether a camera moves with the agent (a model camera whose mode is not fixed, or a tracking
    :class:`FreeCamera`): its clouds are best given in the ``"camera_xy"`` frame."""
    import mujoco

    camera = resolve_camera(model, spec)
    if isinstance(camera, int):
        return int(model.cam_mode[camera]) != int(mujoco.mjtCamLight.mjCAMLIGHT_FIXED)
    return int(camera.type) == int(mujoco.mjtCamera.mjCAMERA_TRACKING)


# ---- segmentation groups by name --------------------------------------------------------------------


def subtree_geoms(model: mujoco.MjModel, body: str | int) -> np.ndarray:
    """Ids of the geoms of ``body`` and of every body below it in the kinematic tree."""
    root = _object_id(model, "body", body) if isinstance(body, str) else int(body)
    parents = np.asarray(model.body_parentid)
    in_tree = np.zeros(model.nbody, dtype=bool)
    in_tree[root] = True
    for b in range(root + 1, model.nbody):  # MuJoCo numbers parents before their children
        in_tree[b] = in_tree[parents[b]]
    return np.flatnonzero(in_tree[np.asarray(model.geom_bodyid)])


def ground_geoms(model: mujoco.MjModel, max_tilt: float = 30.0) -> np.ndarray:
    """Ids of the floor and terrain geoms: height fields, and planes facing up (normal within
    ``max_tilt`` degrees of +z, so the vertical plane walls of an arena are not ground), all fixed to the
    world."""
    import mujoco

    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)  # geom orientations at qpos0
    normal_z = np.asarray(data.geom_xmat).reshape(-1, 9)[:, 8]  # world z of each geom's z axis
    kind = np.asarray(model.geom_type)
    static = np.asarray(model.body_weldid)[np.asarray(model.geom_bodyid)] == 0
    floor = (kind == mujoco.mjtGeom.mjGEOM_PLANE) & (normal_z >= np.cos(np.deg2rad(max_tilt)))
    return np.flatnonzero(static & (floor | (kind == mujoco.mjtGeom.mjGEOM_HFIELD)))


def _names(value: str | Iterable[str]) -> list[str]:
    return [value] if isinstance(value, str) else list(value)


def segmentation_groups(
    model: mujoco.MjModel,
    bodies: Mapping[str, str | Iterable[str]] | None = None,
    geoms: Mapping[str, str | Iterable[str]] | None = None,
    default: str | None = AGENT_GROUP,
) -> SegmentationGroups:
    """A :class:`~sb3_pointcloud.pointcloud.SegmentationGroups` step with groups named by bodies or geoms.

    :param model: the scene.
    :param bodies: group name -> body names; a body brings its whole subtree (``{"robot": "torso"}``).
    :param geoms: group name -> geom names; they override ``bodies`` (``{"ground": "floor"}``).
    :param default: group of every other geom (``None``: keep the points' current group).
    :raises ValueError: for an unknown name, listing the model's names.
    """
    mapping: dict[int, str] = {}
    for group, names in (bodies or {}).items():
        for name in _names(names):
            mapping.update(dict.fromkeys(subtree_geoms(model, name).tolist(), group))
    for group, names in (geoms or {}).items():
        for name in _names(names):
            mapping[_object_id(model, "geom", name)] = group
    if not mapping:
        raise ValueError("segmentation_groups needs at least one body or geom name")
    return SegmentationGroups(mapping, default)


def default_mujoco_processor(
    model: mujoco.MjModel,
    num_points: int | None = None,
    frame: str = "world",
    max_distance: float = DEFAULT_MAX_DISTANCE,
) -> PointCloudProcessor:
    """The default post-processing of a MuJoCo scene, the paper's DMC recipe with an exact ground: drop
    points farther than ``max_distance`` from their camera, label the points of :func:`ground_geoms`
    (upward-facing planes, height fields) ``ground`` by segmentation, so it also works where the floor is
    out of view, and all others ``agent``, then sample ``num_points`` agent points and a third of that
    on the ground.

    :param model: the scene.
    :param num_points: agent points (``None``: 256); the ground gets ``num_points // 3``.
    :param frame: ``"world"`` or ``"camera_xy"`` (origin under the first camera, for tracking cameras).
    :param max_distance: metres.
    """
    agent = DEFAULT_NUM_POINTS if num_points is None else num_points
    floor = ground_geoms(model)
    targets = {AGENT_GROUP: agent, GROUND_GROUP: agent // 3} if len(floor) else {AGENT_GROUP: agent}
    return PointCloudProcessor(
        GroupSampler(targets),
        steps=[
            DistanceClip(max_distance),
            SegmentationGroups(dict.fromkeys(floor.tolist(), GROUND_GROUP), default=AGENT_GROUP),
        ],
        frame=frame,
    )


def needs_segmentation(processor: PointCloudProcessor | None) -> bool:
    """Whether a processor has a step that reads segmentation ids."""
    return processor is not None and any(isinstance(s, SegmentationGroups) for s in processor.steps)


# ---- the env side -----------------------------------------------------------------------------------


def mujoco_model_data(env: gym.Env) -> tuple[mujoco.MjModel, Any]:
    """``(MjModel, data source)`` of a MuJoCo env: Gymnasium's ``MujocoEnv`` (``model`` / ``data``), or a
    dm_control-based env (``physics``). The data source is a callable returning the current ``MjData``.

    :raises ValueError: if ``env`` is not simulated by MuJoCo.
    """
    import mujoco

    base: Any = env.unwrapped
    model, data = getattr(base, "model", None), getattr(base, "data", None)
    if isinstance(model, mujoco.MjModel) and isinstance(data, mujoco.MjData):
        return model, lambda: base.data
    physics = getattr(base, "physics", None)
    if physics is not None and isinstance(getattr(physics.model, "ptr", None), mujoco.MjModel):
        return physics.model.ptr, lambda: base.physics.data.ptr
    raise ValueError(
        f"{type(base).__name__} is not a MuJoCo env: point clouds of a MuJoCo scene need a Gymnasium "
        "MujocoEnv (unwrapped.model / unwrapped.data, e.g. HalfCheetah-v5) or a dm_control env "
        "(unwrapped.physics); other envs must implement render_camera_frames() themselves "
        "(sb3_pointcloud.common.wrappers.CameraFrameSource)"
    )


class MujocoCameraRig:
    """Several :class:`~sb3_pointcloud.envs.rendering.MujocoCamera` on one model, rendered together.

    :param model: the scene.
    :param cameras: the cameras (:data:`CameraSpec`), at least one.
    :param width: image width in pixels (every camera).
    :param height: image height in pixels.
    :param segmentation: also render geom ids (a second render pass per camera).
    :param render_kwargs: passed to every ``MujocoCamera`` (``shadows``, ``reflections``, ``skybox``,
        ``shadow_size``); default: no skybox, a 256² shadow map (as DMCEnv).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        cameras: Sequence[CameraSpec],
        width: int = 84,
        height: int = 84,
        segmentation: bool = True,
        **render_kwargs: Any,
    ):
        cameras = camera_list(cameras, ())
        if not (width >= 1 and height >= 1):
            raise ValueError(f"Image size must be positive, got {width}x{height}")
        options = {"skybox": False, "shadow_size": 256, **render_kwargs}
        self.model = model
        self.cameras = [
            MujocoCamera(
                model, resolve_camera(model, spec), width, height, segmentation=segmentation, **options
            )
            for spec in cameras
        ]
        for i, camera in enumerate(self.cameras):
            if camera.camera_id < 0:
                camera.name = f"free{i}"

    def render(self, data: mujoco.MjData) -> list[CameraFrame]:
        """One frame per camera of the current state of ``data``."""
        return [camera.render(data) for camera in self.cameras]

    def close(self) -> None:
        for camera in self.cameras:
            camera.close()


class MujocoCameraFrames(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Give a MuJoCo env ``render_camera_frames()``: RGB-D (+ geom-id) frames of the given cameras.

    Frames are rendered on demand and cached until the next ``reset`` / ``step``; observations, rewards
    and the env's own ``render()`` are unchanged. It pickles like any Gymnasium wrapper and creates its GL
    contexts on the first render, so it works under ``SubprocVecEnv`` (see
    :mod:`~sb3_pointcloud.envs.rendering` for the start method).

    :param env: a Gymnasium ``MujocoEnv`` or a dm_control-based env (:func:`mujoco_model_data`).
    :param cameras: cameras (:data:`CameraSpec`); ``None``: :func:`default_cameras`.
    :param width: image width in pixels.
    :param height: image height in pixels.
    :param segmentation: render geom ids into ``CameraFrame.segmentation``.
    :param render_kwargs: passed to :class:`MujocoCameraRig`.
    """

    def __init__(
        self,
        env: gym.Env,
        cameras: Sequence[CameraSpec] | None = None,
        width: int = 84,
        height: int = 84,
        segmentation: bool = True,
        **render_kwargs: Any,
    ):
        gym.utils.RecordConstructorArgs.__init__(
            self, cameras=cameras, width=width, height=height, segmentation=segmentation, **render_kwargs
        )
        super().__init__(env)
        model, self._data = mujoco_model_data(env)
        self.camera_specs = camera_list(cameras, default_cameras(model))
        self.rig = MujocoCameraRig(model, self.camera_specs, width, height, segmentation, **render_kwargs)
        self._frames: list[CameraFrame] | None = None

    def render_camera_frames(self) -> list[CameraFrame]:
        """The frames of the current state, one per camera."""
        if self._frames is None:
            self._frames = self.rig.render(self._data())
        return self._frames

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        self._frames = None
        return self.env.reset(seed=seed, options=options)

    def step(self, action):
        self._frames = None
        return self.env.step(action)

    def close(self) -> None:
        self.rig.close()
        super().close()


class CameraImageObservation(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """``rgb`` / ``rgbd`` observations (uint8, channels last) of the first camera of a
    :class:`MujocoCameraFrames` env.

    :param env: an env with ``render_camera_frames()``.
    :param obs_mode: ``"rgb"`` or ``"rgbd"``.
    :param width: image width.
    :param height: image height.
    :param depth_range: ``(near, far)`` metres mapped to ``0..255`` (``rgbd``).
    """

    def __init__(
        self,
        env: gym.Env,
        obs_mode: str,
        width: int,
        height: int,
        depth_range: tuple[float, float] = (0.0, DEFAULT_MAX_DISTANCE),
    ):
        gym.utils.RecordConstructorArgs.__init__(
            self, obs_mode=obs_mode, width=width, height=height, depth_range=depth_range
        )
        super().__init__(env)
        self.obs_mode, self.depth_range = obs_mode, depth_range
        self.observation_space = image_space(obs_mode, height, width)
        self._frames = env.get_wrapper_attr("render_camera_frames")

    def observation(self, observation: Any) -> np.ndarray:
        return frame_to_image(self._frames()[0], self.obs_mode, self.depth_range)


def finish_observation(
    env: gym.Env,
    obs_mode: str,
    processor: PointCloudProcessor | None,
    frame_stack: int,
    include_state: bool,
    width: int,
    height: int,
) -> gym.Env:
    """Point cloud, image or state observations of a :class:`MujocoCameraFrames` env, stacked."""
    if obs_mode in ("rgb", "rgbd"):
        env = CameraImageObservation(env, obs_mode, width, height)
        return wrap_observation(env, obs_mode, None, frame_stack, include_state)
    return wrap_observation(env, obs_mode, processor, frame_stack, include_state)
