"""SB3 ``VecEnv`` over ManiSkill3's batched GPU simulation (``sim_backend="physx_cuda"``, many envs in
one process). Clouds are grouped, dropped and sampled for all envs at once in torch on the GPU
(:func:`~sb3_pointcloud.envs.maniskill.processing.process_batched`); only the fixed-size result is
copied to numpy for SB3. Finished envs are reset in place (ManiSkill partial reset), and their last
observation goes to ``info["terminal_observation"]`` as SB3 expects.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any, cast

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvObs, VecEnvStepReturn

from sb3_pointcloud.envs.maniskill.adapter import make_maniskill_env, resolve_targets, to_numpy
from sb3_pointcloud.envs.maniskill.processing import (
    flatten_state,
    maniskill_layout,
    process_batched,
    segmentation_lut,
    state_dim,
    to_base_frame,
)
from sb3_pointcloud.envs.maniskill.tasks import ManiSkillTask, get_task
from sb3_pointcloud.pointcloud.layout import POINTS_KEY, STATE_KEY, PointCloudBox


class ManiSkillPointCloudVecEnv(VecEnv):
    """``num_envs`` ManiSkill3 envs simulated and rendered together on the GPU, as an SB3 ``VecEnv`` with
    the observations of :class:`~sb3_pointcloud.envs.maniskill.adapter.ManiSkillPointCloudEnv`
    (``Dict(points (N, 9), state)``), processed batched in torch on the simulation device.

    Paper: https://arxiv.org/abs/2306.06799 (Appendix A: ground removed, 800 target + 400 robot points).

    :param task: short name (``"PickCube"``), ManiSkill id or :class:`ManiSkillTask`.
    :param num_envs: parallel envs.
    :param points_per_group: points per group among ``robot`` / ``target`` / ``other``.
    :param drop_ground: drop ground points; else they count as ``other``.
    :param drop_table: drop table points; else they count as ``other``.
    :param frame: ``"world"`` or ``"base"`` (robot root link frame).
    :param max_episode_steps: episode length (default: ManiSkill's for the task).
    :param seed: seed of the first reset and of the point sampling.
    :param sim_backend: ``"physx_cuda"`` (default) or ``"physx_cpu"`` (then ``num_envs`` must be 1).
    :param maniskill_kwargs: other keyword arguments of ManiSkill's ``gym.make`` (``reward_mode``, ...).
    """

    def __init__(
        self,
        task: str | ManiSkillTask,
        num_envs: int,
        points_per_group: Mapping[str, int] | None = None,
        drop_ground: bool = True,
        drop_table: bool = True,
        frame: str = "world",
        max_episode_steps: int | None = None,
        seed: int | None = None,
        sim_backend: str = "physx_cuda",
        **maniskill_kwargs: Any,
    ):
        self.task = task if isinstance(task, ManiSkillTask) else get_task(task)
        maniskill_kwargs.setdefault("reward_mode", "normalized_dense")
        self.env = make_maniskill_env(
            self.task, num_envs=num_envs, sim_backend=sim_backend, **maniskill_kwargs
        )
        self.base: Any = cast(
            Any, self.env.unwrapped
        )  # ManiSkill's TimeLimitWrapper is replaced by our own counter
        self.device = self.base.device
        self.frame, self.drop_ground, self.drop_table = frame, drop_ground, drop_table
        self.targets = resolve_targets(points_per_group, drop_table)
        self.layout = maniskill_layout(sum(self.targets.values()))
        self.max_episode_steps = max_episode_steps or self.task.max_episode_steps
        self._generator = th.Generator(device=self.device)
        self._generator.manual_seed(0 if seed is None else seed)
        self._seed = seed
        self._lut = th.as_tensor(
            segmentation_lut(self.base, self.task, drop_ground, drop_table), device=self.device
        )
        observation_space = spaces.Dict(
            {
                POINTS_KEY: PointCloudBox(self.layout),
                STATE_KEY: spaces.Box(
                    -np.inf, np.inf, (state_dim(self.base.single_observation_space),), dtype=np.float32
                ),
            }
        )
        act = self.base.single_action_space
        action_space = spaces.Box(
            np.asarray(act.low, np.float32), np.asarray(act.high, np.float32), dtype=np.float32
        )
        self.render_mode = getattr(self.base, "render_mode", None)  # read by VecEnv.__init__
        super().__init__(num_envs, observation_space, action_space)
        self._actions: th.Tensor | None = None

    # ---- observations -------------------------------------------------------------------------------
    def process(self, obs: Mapping[str, Any]) -> dict[str, th.Tensor]:
        """ManiSkill's batched observation → ``{"points": (B, N, 9), "state": (B, D)}`` torch tensors."""
        pc = obs["pointcloud"]
        out = process_batched(
            pc["xyzw"], pc["rgb"], pc["segmentation"], self._lut, self.targets, self._generator
        )
        points = out["points"]
        if self.frame == "base":
            pose = self.base.agent.robot.pose.to_transformation_matrix()
            points = th.cat([to_base_frame(points[..., :3], pose), points[..., 3:]], dim=-1)
        return {POINTS_KEY: points, STATE_KEY: flatten_state(obs)}

    @staticmethod
    def _numpy(obs: Mapping[str, th.Tensor]) -> dict[str, np.ndarray]:
        return {k: v.detach().cpu().numpy().astype(np.float32) for k, v in obs.items()}

    # ---- VecEnv API -------------------------------------------------------------------------------
    def reset(self) -> VecEnvObs:
        seed: Any = self._seed
        if any(s is not None for s in self._seeds):  # VecEnv.seed(): one seed per env
            seed = [int(s) if s is not None else 0 for s in self._seeds]
            self._generator.manual_seed(seed[0])
        obs, info = self.base.reset(seed=seed)
        self._seed, self._seeds = None, [None] * self.num_envs
        if to_numpy(info.get("reconfigure", False)) is True:
            self._lut = th.as_tensor(
                segmentation_lut(self.base, self.task, self.drop_ground, self.drop_table), device=self.device
            )
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return self._numpy(self.process(obs))

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = th.as_tensor(np.asarray(actions, dtype=np.float32), device=self.device)

    def step_wait(self) -> VecEnvStepReturn:
        obs, reward, terminated, _, info = self.base.step(self._actions)
        truncated = self.base.elapsed_steps >= self.max_episode_steps
        dones = th.logical_or(terminated, truncated)
        processed = self._numpy(self.process(obs))
        success = info.get("success")
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        done_np = dones.cpu().numpy()
        if done_np.any():
            env_idx = th.nonzero(dones).reshape(-1)
            trunc_np, term_np = truncated.cpu().numpy(), terminated.cpu().numpy()
            for i in np.flatnonzero(done_np):
                infos[i]["terminal_observation"] = {k: v[i] for k, v in processed.items()}
                infos[i]["TimeLimit.truncated"] = bool(trunc_np[i] and not term_np[i])
                if success is not None:
                    infos[i]["is_success"] = bool(success[i])
            reset_obs, _ = self.base.reset(options={"env_idx": env_idx})
            fresh = self._numpy(self.process(reset_obs))
            for key in processed:
                processed[key][done_np] = fresh[key][done_np]
        return (
            processed,
            reward.detach().float().cpu().numpy().reshape(self.num_envs),
            done_np.astype(bool),
            infos,
        )

    def close(self) -> None:
        self.env.close()

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [getattr(self, attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs):
        result = getattr(self.base, method_name)(*method_args, **method_kwargs)
        return [result for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        frame = self.base.render()
        frames: Any = frame.cpu().numpy() if isinstance(frame, th.Tensor) else frame
        return [None if frames is None else np.asarray(frames[i]) for i in range(self.num_envs)]

    def _get_indices(self, indices: VecEnvIndices) -> Iterable[int]:
        if indices is None:
            return range(self.num_envs)
        return [indices] if isinstance(indices, int) else indices
