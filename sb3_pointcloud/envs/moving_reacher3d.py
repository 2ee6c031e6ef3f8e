"""Moving-target 3D Reacher: a one-step velocity task that a single frame cannot solve.

The scene is :mod:`~sb3_pointcloud.envs.reacher3d`'s (agent sphere, target sphere, one fixed camera), but
the target moves with a random constant velocity ``v``: the agent observes the last ``frame_stack``
frames of its trajectory, at positions ``g - j v`` for ``j = frame_stack, ..., 1`` (oldest first), and must
move onto ``g``, where the target will be one step after the last frame. The return is
``-||g - (x0 + Δx)||``.

It measures the temporal encoding that the paper ("Efficacy of multi-frame stacking",
https://arxiv.org/abs/2306.06799) leaves open, in a budget that fits a CPU: an episode is one step, so
nothing but the encoder decides whether the velocity is read from the frames.

- ``(g, v)`` are drawn the same way whatever ``frame_stack`` (1 to :data:`MAX_FRAMES`): the whole
  trajectory ``g - j v, j = 0..MAX_FRAMES`` lies in the workspace ``[-10, 10]^3``, so scores with 1, 2 and
  3 frames are comparable.
- Speeds ``||v|| ~ U[3, 6]`` m per frame, uniform directions; ``||g - x0|| ∈ [5, 15]``.
- Reference scores (:func:`reference_distances`, ``python -m sb3_pointcloud.envs.moving_reacher3d``):
  the random policy; the best single-frame policy, which must guess zero velocity and moves onto the last
  seen target (its expected distance is ``E||v||``, 4.1 m: slow targets stay in the box more often);
  the oracle (0).
- Frames are stacked as everywhere in the package: clouds along the points axis with one-hot frame ids,
  images and states along the last axis (``ChannelFrameStack``'s layout).

**Multi-step (chase) variant**, ``episode_steps > 1`` (:data:`CHASE_KWARGS`: 10 steps, ``action_scale=8``):
after each step the target moves on (``v`` per step, bouncing off the workspace walls), the frames show the
last ``frame_stack`` instants of both spheres, and the reward of every step is ``-||g_t - x_t||`` for the
target's next position ``g_t``. With the smaller action bound the agent cannot jump onto the target from
its start and must intercept it over several steps, so the task has dynamics and credit assignment, and
still needs the velocity: a single-frame policy trails the target by about ``||v||``.
"""

from __future__ import annotations

import argparse
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_pointcloud.common.checks import as_whole_number
from sb3_pointcloud.common.wrappers.pointcloud import PointCloudSequenceObservation
from sb3_pointcloud.envs.ids import CHASE_KWARGS as CHASE_KWARGS  # re-exported
from sb3_pointcloud.envs.ids import MOVING_REACHER3D_ID as MOVING_REACHER3D_ID
from sb3_pointcloud.envs.obs_modes import (
    BASE_MODES,
    channel_stacked_space,
    check_num_points,
    check_obs_mode,
    frame_to_image,
)
from sb3_pointcloud.envs.reacher3d import NUM_POINTS, WORKSPACE, Reacher3DEnv, reacher3d_processor
from sb3_pointcloud.pointcloud.camera import CameraFrame

#: Most frames a trajectory is drawn for (and the most that can be observed)
MAX_FRAMES = 3


class MovingReacher3DEnv(Reacher3DEnv):
    """3D Reacher with a target moving at constant velocity, observed over ``frame_stack`` frames.

    Built on the motivating example of https://arxiv.org/abs/2306.06799 (Sec. 3.1) to measure multi-frame
    encoders (Sec. "Efficacy of multi-frame stacking"). One step per episode.

    Observations, frames oldest first: ``"state"`` = ``frame_stack x [x0, r0, x1_t, r1]`` float32,
    ``"rgb"`` / ``"rgbd"`` = ``(H, W, 3 k)`` / ``(H, W, 4 k)`` uint8. Point clouds:
    :func:`make_moving_reacher3d` or ``gym.make("sb3_pointcloud/MovingReacher3D-v0")``.

    :param obs_mode: ``"state"``, ``"rgb"`` or ``"rgbd"``.
    :param frame_stack: frames observed, 1 to :data:`MAX_FRAMES`.
    :param speed_range: range of the target's speed, metres per frame.
    :param episode_steps: steps per episode: 1 (the one-step task) or more (the chase task, where the
        target moves on after every step and bounces off the workspace walls; see :data:`CHASE_KWARGS`).
    :param kwargs: passed to :class:`~sb3_pointcloud.envs.reacher3d.Reacher3DEnv` (``image_size``,
        ``radius_range``, ``distance_range`` between the agent and the goal, ``action_scale`` ...).
    """

    def __init__(
        self,
        obs_mode: str = "state",
        frame_stack: int = 2,
        speed_range: tuple[float, float] = (3.0, 6.0),
        episode_steps: int = 1,
        **kwargs: Any,
    ):
        super().__init__(obs_mode=obs_mode, **kwargs)
        self.episode_steps = as_whole_number(episode_steps, "episode_steps (steps per episode)")
        self.frame_stack = as_whole_number(frame_stack, "frame_stack (frames observed)")
        if self.frame_stack > MAX_FRAMES:
            raise ValueError(f"frame_stack must be between 1 and {MAX_FRAMES}, got {frame_stack}")
        if not 0 <= speed_range[0] <= speed_range[1] <= 2 * WORKSPACE / MAX_FRAMES:
            bound = 2 * WORKSPACE / MAX_FRAMES
            raise ValueError(f"speed_range must satisfy 0 <= low <= high <= {bound:.2f}, got {speed_range}")
        self.speed_range = speed_range
        space = self.observation_space
        assert isinstance(space, spaces.Box)
        self.observation_space = channel_stacked_space(space, self.frame_stack)
        self.velocity = np.zeros(3)
        self._steps = 0
        self._seen_targets = np.zeros((self.frame_stack, 3))  # the target in the observed frames
        self._seen_agents = np.zeros((self.frame_stack, 3))  # the agent in the observed frames
        self._sequence: list[list[CameraFrame]] | None = None

    @property
    def goal(self) -> np.ndarray:
        """Where the target is one step after the last observed frame (``self.target_pos``)."""
        return self.target_pos

    def seen_target_positions(self) -> np.ndarray:
        """The target in the observed frames, oldest first, ``(frame_stack, 3)``."""
        return self._seen_targets.copy()

    def _sample_trajectory(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(x0, g, v)``: the whole trajectory ``g - j v, j <= MAX_FRAMES`` inside the workspace."""
        d_min, d_max = self.distance_range
        steps_back = np.arange(MAX_FRAMES + 1)[:, None]
        for _ in range(100_000):
            x0, goal = self.np_random.uniform(-WORKSPACE, WORKSPACE, size=(2, 3))
            direction = self.np_random.normal(size=3)
            velocity = self.np_random.uniform(*self.speed_range) * direction / np.linalg.norm(direction)
            trajectory = goal - steps_back * velocity
            if d_min <= np.linalg.norm(goal - x0) <= d_max and np.all(np.abs(trajectory) <= WORKSPACE):
                return x0, goal, velocity
        raise RuntimeError("Could not sample a trajectory inside the workspace; lower speed_range")

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        gym.Env.reset(self, seed=seed)
        self.agent_pos, self.target_pos, self.velocity = self._sample_trajectory()
        self.radii = self.np_random.uniform(*self.radius_range, size=2)
        self._initial_distance = float(np.linalg.norm(self.target_pos - self.agent_pos))
        steps_back = np.arange(self.frame_stack, 0, -1)[:, None]
        self._seen_targets = self.target_pos - steps_back * self.velocity
        self._seen_agents = np.tile(self.agent_pos, (self.frame_stack, 1))  # the agent waited at x0
        self._steps = 0
        self._sequence = None
        self._update_scene()
        info = {"initial_distance": self._initial_distance, "speed": float(np.linalg.norm(self.velocity))}
        return self._observation(), info

    def _observation(self) -> np.ndarray:
        if self.obs_mode == "state":
            frames = zip(self._seen_agents, self._seen_targets, strict=True)
            return np.concatenate(
                [[*x, self.radii[0], *p, self.radii[1]] for x, p in frames], dtype=np.float32
            )
        images = [
            frame_to_image(frames[0], self.obs_mode, self.depth_range) for frames in self.render_sequence()
        ]
        return np.concatenate(images, axis=-1)

    def step(self, action):
        if self.episode_steps > 1:  # the chase: the agent stays in view
            action = np.clip(
                action,
                (-WORKSPACE - self.agent_pos) / self.action_scale,
                (WORKSPACE - self.agent_pos) / self.action_scale,
            )
        info = {**self._move_agent(action), "speed": float(np.linalg.norm(self.velocity))}
        self._steps += 1
        # time passes: the target reaches the goal (the newest frame) and moves on
        self._seen_targets = np.concatenate([self._seen_targets[1:], self.target_pos[None]])
        self._seen_agents = np.concatenate([self._seen_agents[1:], self.agent_pos[None]])
        self.target_pos, self.velocity = bounce(self.target_pos + self.velocity, self.velocity)
        self._sequence = None
        self._update_scene()
        ended = self._steps >= self.episode_steps
        # one step: the task ends (terminal); the chase: a time limit (truncation), as in DMC
        terminated, truncated = ended and self.episode_steps == 1, ended and self.episode_steps > 1
        return self._observation(), -info["distance"], terminated, truncated, info

    def render_camera_frames(self) -> list[CameraFrame]:
        """The last observed frame (never the goal, which the camera must not reveal)."""
        return self.render_sequence()[-1]

    def render_sequence(self) -> list[list[CameraFrame]]:
        """The camera frames of the observed frames, oldest first (cached until the next reset)."""
        if self._sequence is None:
            agent, goal = self.agent_pos.copy(), self.target_pos.copy()
            sequence = []
            for agent_then, target_then in zip(self._seen_agents, self._seen_targets, strict=True):
                self.agent_pos, self.target_pos = agent_then, target_then
                self._update_scene()
                sequence.append([self.camera.render(self.data)])
            self.agent_pos, self.target_pos = agent, goal
            self._update_scene()
            self._sequence = sequence
        return self._sequence


def bounce(position: np.ndarray, velocity: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Reflect a position that left the workspace ``[-10, 10]^3`` back in, and its velocity with it
    (speeds are below the workspace's width, so one reflection per axis suffices)."""
    outside = np.abs(position) > WORKSPACE
    wall = np.sign(position) * WORKSPACE
    return np.where(outside, 2 * wall - position, position), np.where(outside, -velocity, velocity)


def make_moving_reacher3d(
    obs_mode: str = "pointcloud",
    frame_stack: int = 2,
    num_points: int | None = None,
    include_state: bool = False,
    **kwargs: Any,
) -> gym.Env:
    """Moving-target 3D Reacher in any observation mode (the entry point of
    ``sb3_pointcloud/MovingReacher3D-v0``).

    :param obs_mode: ``"state"``, ``"rgb"``, ``"rgbd"`` or ``"pointcloud"`` (``(k * num_points, 6 + k)``
        with one-hot frame ids when ``k > 1``).
    :param frame_stack: frames observed (``k``), 1 to :data:`MAX_FRAMES`; 2 is the fewest that solve it.
    :param num_points: points per frame (``None``: Reacher3D's 128); point-cloud mode only.
    :param include_state: ``pointcloud`` mode: ``Dict(points, state)`` (the state of every frame).
    :param kwargs: passed to :class:`MovingReacher3DEnv`.
    """
    check_obs_mode(obs_mode)
    check_num_points(num_points, obs_mode)
    base_mode = "state" if obs_mode == "pointcloud" else obs_mode
    env = MovingReacher3DEnv(
        obs_mode=check_obs_mode(base_mode, BASE_MODES), frame_stack=frame_stack, **kwargs
    )
    if obs_mode != "pointcloud":
        if include_state:
            raise ValueError("include_state is only meaningful for obs_mode='pointcloud'")
        return env
    processor = reacher3d_processor(NUM_POINTS if num_points is None else num_points)
    return PointCloudSequenceObservation(env, processor, include_state=include_state)


def _default_num_points(env_kwargs: dict[str, Any]) -> int:
    return NUM_POINTS


#: What ``num_points=None`` resolves to (read by the Optuna sampler, :mod:`sb3_pointcloud.zoo`).
make_moving_reacher3d.default_num_points = _default_num_points  # type: ignore[attr-defined]


def reference_distances(episodes: int = 2000, seed: int = 0, **env_kwargs: Any) -> dict[str, float]:
    """Mean distance per step of three reference policies, to read results against (the one-step task:
    the final distance).

    - ``random``: uniform actions.
    - ``single_frame``: the best a policy that sees one frame can do, i.e. assume zero velocity and move
      (as far as the action bound allows) onto the last seen target; in the one-step task its distance is
      the speed, ``E||v||``.
    - ``oracle``: moves onto the goal, as far as the action bound allows (0 in the one-step task).

    Computed from the env's state (no rendering); the same for every ``frame_stack``.

    :param episodes: episodes per policy.
    :param seed: seed of the first episode.
    :param env_kwargs: passed to :class:`MovingReacher3DEnv` (``speed_range``, ``episode_steps``,
        ``action_scale`` ...).
    """
    env = MovingReacher3DEnv(obs_mode="state", **env_kwargs)
    action_rng = np.random.default_rng(seed)
    policies = {
        "random": lambda: action_rng.uniform(-1.0, 1.0, size=3),
        "single_frame": lambda: (env.seen_target_positions()[-1] - env.agent_pos) / env.action_scale,
        "oracle": lambda: (env.goal - env.agent_pos) / env.action_scale,
    }
    distances = {}
    for name, policy in policies.items():
        total = 0.0
        for episode in range(episodes):
            env.reset(seed=seed + episode)
            for _ in range(env.episode_steps):
                total += env.step(policy())[4]["distance"]  # the env clips to the action bound
        distances[name] = total / (episodes * env.episode_steps)
    env.close()
    return distances


def reference_returns(episodes: int = 2000, **env_kwargs: Any) -> dict[str, float]:
    """:func:`reference_distances` of the single-frame and oracle policies as mean returns (``-distance``
    summed over an episode), named for tables and learning curves (the experiment runner computes the random
    policy itself)."""
    distances = reference_distances(episodes, **env_kwargs)
    steps = env_kwargs.get("episode_steps", 1)
    return {
        "best single-frame policy (zero velocity)": -steps * distances["single_frame"],
        "oracle": -steps * distances["oracle"],
    }


def chase_reference_returns(episodes: int = 500) -> dict[str, float]:
    """:func:`reference_returns` of the chase task (:data:`CHASE_KWARGS`), for the experiment runner."""
    return reference_returns(episodes, **CHASE_KWARGS)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=f"Expected final distance (m) of the reference policies on {MOVING_REACHER3D_ID}",
        epilog="example: python -m sb3_pointcloud.envs.moving_reacher3d --episodes 2000",
    )
    parser.add_argument("--episodes", type=int, default=2000, help="episodes per policy")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--speed", type=float, nargs=2, default=(3.0, 6.0), help="speed range, m per frame")
    parser.add_argument("--chase", action="store_true", help="the multi-step chase task (CHASE_KWARGS)")
    args = parser.parse_args(argv)
    kwargs = CHASE_KWARGS if args.chase else {}
    distances = reference_distances(args.episodes, args.seed, speed_range=tuple(args.speed), **kwargs)
    what = "chase, mean distance per step" if args.chase else "final distance"
    print(f"MovingReacher3D references over {args.episodes} episodes ({what}, m; reward = -distance):")
    for name, value in distances.items():
        print(f"  {name:>12}: {value:6.2f}")


if __name__ == "__main__":
    main()
