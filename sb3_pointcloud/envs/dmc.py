"""The six PlaNet-benchmark tasks of the DeepMind Control Suite as Gymnasium envs (paper Sec. 5.1,
Appendix A.1).

Episodes are 1000 simulator steps, i.e. ``1000 / action_repeat`` agent steps, ending with
``truncated=True`` (``terminated`` stays False: these tasks have no terminal states). Rewards of the
repeated steps are summed. Images are 84x84 from camera 0.

Point clouds (:func:`make_dmc`) follow Appendix A.1.4: lift the 84x84 RGB-D frame, drop points farther
than 10 m from the camera, label ``z < min z + 0.008`` as ground, then sample the task's agent target
(:data:`PLANET_TASKS`) and a third of it on the ground, xyz + rgb. Camera 0 of cheetah and walker tracks
the agent, so the default coordinate frame ``"camera_xy"`` keeps world orientation and world height but
puts the origin under the camera (the paper's code); ``frame="world"`` gives plain world coordinates.
Note that cartpole's floor lies at ``z = -0.05``, the other floors at ``z = 0``; camera 0 sees the floor in
all six tasks, so ``min z`` is the floor. Before sampling, a random-policy frame has on average (agent /
ground points): cartpole 238 / 2422, reacher 564 / 6492, cheetah 296 / 952, finger 500 / 1764,
ball_in_cup 74 / 1762, walker 505 / 2961 (``python -m sb3_pointcloud.envs.stats``); ball_in_cup and often
cartpole have fewer agent points than their target, so theirs are padded by repeats. ``rgbd`` maps
depth 0-10 m to 0-255.

Rendering (:class:`~sb3_pointcloud.envs.rendering.MujocoCamera` on ``physics.model.ptr``) is one
``mjr_render`` without MSAA, so depth is exact. Shadows and reflections are kept, as in dm_control, but
with a 256² instead of a 4096² shadow map: the shadow pass draws the whole map, which on Mesa llvmpipe
makes an 84x84 frame take 30-45 ms with 4096², 5-7 ms with 1024² and 3-5 ms with 256², while the image
barely changes (mean absolute difference to 4096² below 0.1 / 255 on every task, over 20 random-policy
frames; a few shadow-edge pixels differ, as they do with 1024²). Depth is unaffected. Against
``physics.render`` (MSAA 4x) the mean absolute RGB difference is 0.6-0.8 / 255, all at object edges.
Turning shadows off (``shadows=False``) saves a few more ms but changes the agent's view (mean
difference 0.5-26 / 255). ``python benchmarks/envs.py`` compares a point-cloud step with a state step
plus one bare render of the same camera.

Seeding: ``reset(seed=s)`` reseeds the task's ``RandomState`` from ``s``, so episodes reproduce exactly.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_pointcloud.envs.ids import DMC_FRAME_STACK, PLANET_TASKS
from sb3_pointcloud.envs.obs_modes import (
    BASE_MODES,
    check_num_points,
    check_obs_mode,
    frame_to_image,
    image_space,
    wrap_observation,
)
from sb3_pointcloud.envs.rendering import MujocoCamera, ensure_headless_gl
from sb3_pointcloud.pointcloud.camera import CameraFrame
from sb3_pointcloud.pointcloud.processing import (
    BoxCrop,
    DistanceClip,
    GroundSplit,
    GroupSampler,
    PointCloudProcessor,
)

ensure_headless_gl()
from dm_control import suite  # noqa: E402  (after choosing the GL backend)

EPISODE_SIM_STEPS = 1000
DISTANCE_CLIP = 10.0
GROUND_TOLERANCE = 0.008


def task_defaults(domain: str, task: str) -> tuple[int, int]:
    """``(action_repeat, agent_points)`` of a PlaNet task (paper, Appendix A.1)."""
    try:
        return PLANET_TASKS[(domain, task)]
    except KeyError:
        raise ValueError(f"{domain}-{task} is not a PlaNet task; pass action_repeat and num_points") from None


class DMCEnv(gym.Env):
    """A DeepMind Control Suite task with action repeat and image observations, as used in
    *On the Efficacy of 3D Point Cloud Reinforcement Learning* (https://arxiv.org/abs/2306.06799).

    Point clouds: :func:`make_dmc` or ``gym.make("sb3_pointcloud/dmc-<domain>-<task>-v0")``.

    :param domain: dm_control domain, e.g. ``"cheetah"``.
    :param task: task of the domain, e.g. ``"run"``.
    :param obs_mode: ``"state"`` (the flattened dm_control observation dict, float32), ``"rgb"``
        ((84, 84, 3) uint8) or ``"rgbd"`` ((84, 84, 4) uint8).
    :param action_repeat: simulator steps per agent step (``None``: the PlaNet value of the task).
    :param image_size: square image side in pixels.
    :param camera_id: dm_control camera.
    :param depth_range: ``(near, far)`` metres mapped to ``0..255`` in ``rgbd`` mode (far = the clip).
    :param shadows: render shadows (as dm_control does).
    :param reflections: render floor reflections (as dm_control does).
    :param shadow_size: shadow-map size (``None``: the model's, 4096; the default 256 gives the same image
        within 0.1 / 255 on average, several times faster on software GL).
    :param render_mode: ``"rgb_array"`` (the observation camera's image) or ``None``.
    :param environment_kwargs: passed to ``suite.load`` (e.g. ``{"flat_observation": True}``).
    """

    #: restored with the RNGs by an exact resume (sb3_pointcloud.common.checkpoints): whether the task's
    #: RandomState has been derived from this env's seed yet
    resume_attributes = ("_task_seeded",)

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(
        self,
        domain: str,
        task: str,
        obs_mode: str = "state",
        action_repeat: int | None = None,
        image_size: int = 84,
        camera_id: int = 0,
        depth_range: tuple[float, float] = (0.0, DISTANCE_CLIP),
        shadows: bool = True,
        reflections: bool = True,
        shadow_size: int | None = 256,
        render_mode: str | None = None,
        environment_kwargs: dict | None = None,
    ):
        self.obs_mode = check_obs_mode(obs_mode, BASE_MODES)
        if action_repeat is None:
            action_repeat = task_defaults(domain, task)[0]
        if action_repeat < 1:
            raise ValueError(f"action_repeat must be >= 1, got {action_repeat}")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"Unsupported render_mode {render_mode!r}")
        self.domain, self.task, self.action_repeat = domain, task, action_repeat
        self.image_size, self.camera_id, self.depth_range = image_size, camera_id, depth_range
        self.render_mode = render_mode
        self.max_episode_steps = -(-EPISODE_SIM_STEPS // action_repeat)
        self._env = suite.load(domain, task, task_kwargs={"random": 0}, environment_kwargs=environment_kwargs)
        fps = 1.0 / (self._env.control_timestep() * action_repeat)
        self.metadata = {**self.metadata, "render_fps": fps}
        self.physics = self._env.physics
        self.camera = MujocoCamera(
            self.physics.model.ptr,
            camera_id,
            image_size,
            image_size,
            shadows=shadows,
            reflections=reflections,
            shadow_size=shadow_size,
        )
        spec = self._env.action_spec()
        self.action_space = spaces.Box(
            spec.minimum.astype(np.float32), spec.maximum.astype(np.float32), dtype=np.float32
        )
        if obs_mode == "state":
            size = sum(int(np.prod(s.shape)) for s in self._env.observation_spec().values())
            self.observation_space: spaces.Space = spaces.Box(-np.inf, np.inf, (size,), dtype=np.float32)
        else:
            self.observation_space = image_space(obs_mode, image_size, image_size)
        self._task_seeded = False
        self._frames: list[CameraFrame] | None = None
        self._time_step: Any = None

    def _observation(self) -> np.ndarray:
        if self.obs_mode == "state":
            values = self._time_step.observation.values()
            return np.concatenate([np.asarray(v, dtype=np.float32).ravel() for v in values])
        return frame_to_image(self.render_camera_frames()[0], self.obs_mode, self.depth_range)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None or not self._task_seeded:
            # The task draws the initial state from its own RandomState: derive it from our seed.
            self._env.task._random = np.random.RandomState(int(self.np_random.integers(2**31)))
            self._task_seeded = True
        self._time_step = self._env.reset()
        self._frames = None
        return self._observation(), {}

    def step(self, action):
        action = np.asarray(action, dtype=np.float64)
        reward = 0.0
        for _ in range(self.action_repeat):
            self._time_step = self._env.step(action)
            reward += self._time_step.reward or 0.0
            if self._time_step.last():
                break
        self._frames = None
        last = self._time_step.last()
        terminated = bool(last and self._time_step.discount == 0.0)
        return self._observation(), reward, terminated, bool(last and not terminated), {}

    def render_camera_frames(self) -> list[CameraFrame]:
        """Camera ``camera_id``'s RGB-D frame of the current state (cached until the next reset / step)."""
        if self._frames is None:
            self._frames = [self.camera.render(self.physics.data.ptr)]
        return self._frames

    def render(self) -> np.ndarray | None:  # type: ignore[override]
        if self.render_mode == "rgb_array":
            return self.render_camera_frames()[0].rgb.copy()
        return None

    def close(self) -> None:
        self.camera.close()
        self._env.close()


def dmc_processor(
    domain: str,
    task: str,
    frame: str = "camera_xy",
    num_points: int | None = None,
    crop: tuple[Sequence[float], Sequence[float]] | None = None,
    ground_points: int | None = None,
) -> PointCloudProcessor:
    """The paper's DMC post-processing: clip at 10 m, ground split at ``min z + 0.008``, sample
    ``num_points`` agent points (``None``: the paper's target for the task) and ``ground_points`` on the
    ground (``None``: a third of the agent's, the paper's; ``0``: no ground point), in coordinate ``frame``
    (``"camera_xy"`` or ``"world"``). ``crop = (low, high)``: keep only the points inside that world box,
    before the ground split (the paper's coordinate clipping; not in its DMC settings, so off by default)."""
    agent = task_defaults(domain, task)[1] if num_points is None else num_points
    ground = agent // 3 if ground_points is None else ground_points
    if not isinstance(ground, int) or ground < 0:
        raise ValueError(f"ground_points must be None or an int >= 0, got {ground_points!r}")
    clips = [] if crop is None else [BoxCrop(*crop)]
    return PointCloudProcessor(
        GroupSampler({"agent": agent, "ground": ground}),
        steps=[DistanceClip(DISTANCE_CLIP), *clips, GroundSplit(GROUND_TOLERANCE)],
        frame=frame,
    )


def make_dmc(
    domain: str,
    task: str,
    obs_mode: str = "pointcloud",
    frame_stack: int = DMC_FRAME_STACK,
    frame: str = "camera_xy",
    num_points: int | None = None,
    include_state: bool = False,
    crop: tuple[Sequence[float], Sequence[float]] | None = None,
    stack_origin: str = "each",
    ground_points: int | None = None,
    **kwargs: Any,
) -> gym.Env:
    """A PlaNet DMC task in any observation mode (the entry point of ``sb3_pointcloud/dmc-*-v0``).

    :param domain: dm_control domain.
    :param task: task of the domain.
    :param obs_mode: ``"state"``, ``"rgb"``, ``"rgbd"`` or ``"pointcloud"`` (xyz + rgb).
    :param frame_stack: frames to stack (clouds along the points axis, images along channels); the default 3
        is the paper's and DrQ's for every DMC experiment, in every observation mode.
    :param frame: point-cloud coordinates, ``"camera_xy"`` (default) or ``"world"``.
    :param num_points: agent points per cloud (``None``: the paper's target; ground gets a third); point-cloud
        mode only.
    :param include_state: ``pointcloud`` mode: ``Dict(points, state)`` observations.
    :param crop: ``pointcloud`` mode: ``(low, high)`` corners of a world box; points outside it are
        dropped before the ground split. E.g. reacher's arena walls, 60% of its agent points under the
        paper's settings: ``crop=ARENA_CROPS["reacher"]`` (:data:`~sb3_pointcloud.envs.ids.ARENA_CROPS`).
    :param stack_origin: ``pointcloud`` mode: ``"each"`` stacked frame centred on its own camera (the paper's
        code; cheetah's and walker's cameras follow the body, so this removes most of its motion between the
        frames) or all in the ``"newest"`` frame's origin, which keeps it (issue 45). cartpole's and
        ball_in_cup's fixed cameras give the same clouds either way.
    :param ground_points: ``pointcloud`` mode: ground points per cloud (``None``: a third of the agent's, the
        paper's; ``0``: none). Static ground points win a large share of PointNet's max-pool without
        carrying any state (issue 44's diagnostics); this trades them for nothing or fewer.
    :param kwargs: passed to :class:`DMCEnv`.
    """
    check_obs_mode(obs_mode)
    check_num_points(num_points, obs_mode)
    if crop is not None and obs_mode != "pointcloud":
        raise ValueError(f"crop only applies to obs_mode='pointcloud', got obs_mode={obs_mode!r}")
    if ground_points is not None and obs_mode != "pointcloud":
        raise ValueError(f"ground_points only applies to obs_mode='pointcloud', got obs_mode={obs_mode!r}")
    env = DMCEnv(domain, task, obs_mode="state" if obs_mode == "pointcloud" else obs_mode, **kwargs)
    processor = None
    if obs_mode == "pointcloud":
        processor = dmc_processor(domain, task, frame, num_points, crop, ground_points)
    return wrap_observation(env, obs_mode, processor, frame_stack, include_state, stack_origin)


def _default_num_points(env_kwargs: dict[str, Any]) -> int:
    return task_defaults(env_kwargs["domain"], env_kwargs["task"])[1]


#: What ``num_points=None`` resolves to (read by the Optuna sampler, :mod:`sb3_pointcloud.zoo`).
make_dmc.default_num_points = _default_num_points  # type: ignore[attr-defined]
