"""Single-env adapter: a ManiSkill3 ``obs_mode="pointcloud"`` env as an SB3-ready Gymnasium env.

ManiSkill3 returns batched torch tensors (batch 1 on the CPU simulation) and a native fused cloud of
all cameras (``pointcloud/xyzw``, ``rgb``, ``segmentation``). :class:`ManiSkillPointCloudEnv` removes
the batch dim, groups the points by segmentation id (robot / target / other, see
:mod:`sb3_pointcloud.envs.maniskill.tasks`), drops background, ground (and by default the table), samples
each group's target count with the package's ``GroupSampler`` and returns numpy ``Dict(points, state)``
observations, float rewards and bool ``terminated`` / ``truncated``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces

from sb3_pointcloud.envs.maniskill.assets import check_assets
from sb3_pointcloud.envs.maniskill.processing import (
    CHANNEL_GROUPS,
    DEFAULT_TARGETS,
    GROUPS,
    cloud_from_maniskill,
    flatten_state,
    maniskill_layout,
    segmentation_lut,
    state_dim,
    to_base_frame,
)
from sb3_pointcloud.envs.maniskill.tasks import ManiSkillTask, get_task
from sb3_pointcloud.envs.maniskill.vulkan import (
    VulkanUnavailableError,
    ensure_vulkan_icd,
    is_vulkan_error,
    vulkan_error_message,
)
from sb3_pointcloud.pointcloud.layout import POINTS_KEY, STATE_KEY, PointCloudBox
from sb3_pointcloud.pointcloud.processing import DropGroups, GroupSampler

FRAMES = ("world", "base")


def resolve_targets(points_per_group: Mapping[str, int] | None, drop_table: bool) -> dict[str, int]:
    """Per-group point counts: the paper's 800 target + 400 robot, plus 400 ``other`` when the table is
    kept (else it would be sampled away)."""
    if points_per_group is not None:
        unknown = set(points_per_group) - set(CHANNEL_GROUPS)
        if unknown:
            raise ValueError(f"points_per_group keys must be among {CHANNEL_GROUPS}, got {sorted(unknown)}")
        return {g: int(points_per_group.get(g, 0)) for g in CHANNEL_GROUPS}
    targets = dict(DEFAULT_TARGETS)
    if not drop_table:
        targets["other"] = 400
    return targets


def to_numpy(value: Any) -> Any:
    """Torch tensors (batch 1) → numpy / python scalars, recursively through dicts."""
    if isinstance(value, Mapping):
        return {k: to_numpy(v) for k, v in value.items()}
    if isinstance(value, th.Tensor):
        array = value.detach().cpu().numpy()
        if array.ndim >= 1 and array.shape[0] == 1:
            array = array[0]
        return array.item() if array.ndim == 0 else array
    return value


def make_maniskill_env(
    task: ManiSkillTask,
    num_envs: int = 1,
    obs_mode: str = "pointcloud",
    reward_mode: str = "normalized_dense",
    sim_backend: str = "physx_cpu",
    render_backend: str | None = None,
    **maniskill_kwargs: Any,
) -> gym.Env:
    """``gym.make`` of the raw ManiSkill3 env with the checks that give clear errors: unknown /
    ManiSkill2-only task, missing assets (before ManiSkill could prompt on stdin), mani_skill not
    installed, no Vulkan device. ``VK_ICD_FILENAMES`` is set to lavapipe first when useful.

    :param render_backend: ``"cpu"`` or ``"gpu"``; default ``"gpu"`` when CUDA is available, else ``"cpu"``.
    """
    check_assets(task)
    ensure_vulkan_icd()  # before mani_skill imports sapien
    try:
        import mani_skill.envs  # noqa: F401  (registers the ManiSkill3 envs)
    except ImportError as error:
        raise ImportError(
            "ManiSkill3 is not installed: `pip install sb3_pointcloud[maniskill]` (mani-skill 3.0.x) "
            "or `SB3PC_MANISKILL=1 bash scripts/setup.sh`"
        ) from error
    if render_backend is None:
        render_backend = "gpu" if th.cuda.is_available() else "cpu"
    try:
        return gym.make(
            task.env_id,
            num_envs=num_envs,
            obs_mode=obs_mode,
            reward_mode=reward_mode,
            sim_backend=sim_backend,
            render_backend=render_backend,
            **maniskill_kwargs,
        )
    except RuntimeError as error:
        if is_vulkan_error(error):
            raise VulkanUnavailableError(vulkan_error_message(error)) from error
        raise


class ManiSkillPointCloudEnv(gym.Wrapper):
    """A one-env ManiSkill3 point-cloud task with fixed-size grouped clouds and numpy I/O for SB3.

    Observation ``Dict``:

    - ``"points"``: :class:`~sb3_pointcloud.pointcloud.PointCloudBox` ``(N, 9)``, channels
      ``x y z r g b seg_robot seg_target seg_other``; xyz in metres in the world frame (``frame="world"``)
      or the robot base frame (``frame="base"``), rgb in [0, 1], one-hot group. ``N`` is the sum of
      ``points_per_group`` (paper: 800 target + 400 robot = 1200).
    - ``"state"``: float32 ``agent/qpos``, ``agent/qvel`` and the task's ``extra/`` entries, flattened.

    ``info["point_cloud"]`` holds the per-group counts of ManiSkill's cloud (before dropping and sampling)
    and whether the sampled cloud was empty;
    ``info["is_success"]`` mirrors ManiSkill's ``success``. Sampling is seeded by ``reset(seed=...)``.

    Paper: https://arxiv.org/abs/2306.06799 (Appendix A: ground removed, 800 target + 400 robot points,
    segmentation appended).

    :param env: the raw ManiSkill3 env (``num_envs=1``, ``obs_mode="pointcloud"``); ManiSkill's own
        wrappers are stripped (time limits belong to Gymnasium's ``TimeLimit`` of the registered id).
    :param task: the task spec (which attributes are the target objects).
    :param points_per_group: points per group among ``robot`` / ``target`` / ``other``.
    :param drop_ground: drop ground points (paper: yes); else they count as ``other``.
    :param drop_table: drop table points; else they count as ``other``.
    :param frame: ``"world"`` or ``"base"`` (robot root link frame).
    :param sampling: ``"uniform"`` or ``"fps"`` (farthest-point) within each group.
    """

    def __init__(
        self,
        env: gym.Env,
        task: ManiSkillTask,
        points_per_group: Mapping[str, int] | None = None,
        drop_ground: bool = True,
        drop_table: bool = True,
        frame: str = "world",
        sampling: str = "uniform",
    ):
        base: Any = env.unwrapped  # ManiSkill's BaseEnv
        if int(base.num_envs) != 1:
            raise ValueError(
                f"ManiSkillPointCloudEnv takes one env, got num_envs={base.num_envs}; "
                "use ManiSkillPointCloudVecEnv for batched GPU simulation"
            )
        if frame not in FRAMES:
            raise ValueError(f"Unknown frame {frame!r}; expected one of {FRAMES}")
        super().__init__(base)
        self.task = task
        self.frame = frame
        self.drop_ground, self.drop_table = drop_ground, drop_table
        self.targets = resolve_targets(points_per_group, drop_table)
        self.sampler = GroupSampler({g: c for g, c in self.targets.items()}, method=sampling)
        dropped = ["background"] + (["ground"] if drop_ground else []) + (["table"] if drop_table else [])
        self._drop = DropGroups(dropped)
        self.layout = maniskill_layout(self.sampler.num_points)
        single = base.single_observation_space
        self.observation_space = spaces.Dict(
            {
                POINTS_KEY: PointCloudBox(self.layout),
                STATE_KEY: spaces.Box(-np.inf, np.inf, (state_dim(single),), dtype=np.float32),
            }
        )
        act = base.single_action_space
        self.action_space = spaces.Box(
            np.asarray(act.low, np.float32), np.asarray(act.high, np.float32), dtype=np.float32
        )
        self._lut = segmentation_lut(base, task, drop_ground, drop_table)
        self._rng = np.random.default_rng()

    @property
    def channel_names(self) -> tuple[str, ...]:
        return self.layout.channel_names

    @property
    def maniskill_env(self) -> Any:
        """The wrapped ManiSkill3 ``BaseEnv``."""
        return self.env.unwrapped

    def _observe(self, obs: dict, info: dict) -> dict[str, np.ndarray]:
        pc = obs["pointcloud"]
        xyzw = pc["xyzw"][0].cpu().numpy()
        cams = obs.get("sensor_param", {})
        cam_pos = next(iter(cams.values()))["cam2world_gl"][0, :3, 3].cpu().numpy() if cams else None
        cloud = cloud_from_maniskill(
            xyzw, pc["rgb"][0].cpu().numpy(), pc["segmentation"][0].cpu().numpy(), self._lut[0], cam_pos
        )
        counts = cloud.counts()  # before dropping: shows what was removed
        cloud = self._drop(cloud)
        index = self.sampler.indices(cloud, self._rng)
        points = np.zeros(self.layout.shape, dtype=np.float32)
        if len(index):
            xyz = cloud.xyz[index]
            if self.frame == "base":
                pose = self.maniskill_env.agent.robot.pose.to_transformation_matrix()[0].cpu().numpy()
                xyz = to_base_frame(xyz, pose)
            groups = cloud.groups[index]
            points[:, 0:3] = xyz
            points[:, 3:6] = cloud.rgb[index]
            for j, name in enumerate(CHANNEL_GROUPS):
                points[:, 6 + j] = groups == GROUPS.index(name)
        info["point_cloud"] = {"counts": counts, "empty": not len(index)}
        state = flatten_state(obs)[0].cpu().numpy().astype(np.float32)
        return {POINTS_KEY: points, STATE_KEY: state}

    def _info(self, info: dict) -> dict:
        out = to_numpy(info)
        if "success" in out:
            out["is_success"] = bool(out["success"])
        return out

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        if seed is not None:
            self._rng = np.random.default_rng([seed, 0x5A31])
        if to_numpy(info.get("reconfigure", False)):  # new objects: new segmentation ids
            self._lut = segmentation_lut(self.maniskill_env, self.task, self.drop_ground, self.drop_table)
        info = self._info(info)
        return self._observe(obs, info), info

    def step(self, action):
        act = th.as_tensor(np.asarray(action, dtype=np.float32), device=self.maniskill_env.device).reshape(
            1, -1
        )
        obs, reward, terminated, truncated, info = self.env.step(act)
        info = self._info(info)
        return (
            self._observe(obs, info),
            float(to_numpy(reward)),
            bool(to_numpy(terminated)),
            bool(to_numpy(truncated)),
            info,
        )

    def render(self):
        frame = self.env.render()
        return to_numpy(frame) if isinstance(frame, th.Tensor) else frame


def make_maniskill_pointcloud_env(
    task: str | ManiSkillTask,
    points_per_group: Mapping[str, int] | None = None,
    drop_ground: bool = True,
    drop_table: bool = True,
    frame: str = "world",
    sampling: str = "uniform",
    reward_mode: str = "normalized_dense",
    sim_backend: str = "physx_cpu",
    render_backend: str | None = None,
    max_episode_steps: int | None = None,
    **maniskill_kwargs: Any,
) -> gym.Env:
    """Entry point of the registered ``sb3_pointcloud/ManiSkill-<Task>-pointcloud-v0`` ids.

    With ``gym.make`` the episode limit comes from the registration (ManiSkill's default) and
    ``max_episode_steps`` of ``gym.make``; called directly, pass ``max_episode_steps`` to get a
    :class:`gymnasium.wrappers.TimeLimit`. Other keyword arguments go to ManiSkill's ``gym.make``
    (e.g. ``robot_uids``, ``sensor_configs``).

    :param task: short name (``"PickCube"``), ManiSkill id or :class:`ManiSkillTask`.
    """
    spec = task if isinstance(task, ManiSkillTask) else get_task(task)
    raw = make_maniskill_env(
        spec,
        num_envs=1,
        reward_mode=reward_mode,
        sim_backend=sim_backend,
        render_backend=render_backend,
        **maniskill_kwargs,
    )
    env: gym.Env = ManiSkillPointCloudEnv(
        raw, spec, points_per_group, drop_ground, drop_table, frame, sampling
    )
    if max_episode_steps is not None:
        env = gym.wrappers.TimeLimit(env, max_episode_steps)
    return env
