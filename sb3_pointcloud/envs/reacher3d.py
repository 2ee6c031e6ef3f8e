"""3D Reacher, the paper's minimal motivating example (Sec. 3.1, Appendix A.3).

A red agent sphere at ``x0`` must move onto a green target sphere at ``x1`` in a single step; the
return is ``-||x1 - (x0 + Δx)||``. RGB images are ambiguous here (a small near sphere looks like a big
far one); a point cloud gives the 3D positions explicitly.

Choices (the paper leaves them open):

- Units: the paper's, the workspace is ``[-10, 10]^3`` (read as metres), so rewards are comparable.
- Radii ``r0, r1 ~ U[1.0, 2.5]`` (larger than the ~0.5 one might guess, so that even the smallest,
  farthest sphere covers ~9 pixels of an 84x84 image; the median is ~47), ``||x0 - x1|| ∈ [5, 15]`` by
  rejection sampling. With one camera a sphere can hide the other (0.6% of episodes).
- Action ``a ∈ [-1, 1]^3`` (SAC's squashed range), ``Δx = action_scale * a`` with ``action_scale = 20``,
  enough to reach any target (per-axis offsets are at most 15).
- One fixed camera (fovy 45°) frames the whole workspace plus the largest radius, ``[-12.5, 12.5]^3``,
  at depths 26-65 m. A grey floor at ``z = -13`` is the only background. The paper drops points deeper
  than 6 (its scale) to remove the background; here a :class:`~sb3_pointcloud.pointcloud.BoxCrop` to
  ``[-12.5, 12.5]^3`` removes exactly the floor (pixels seeing nothing have no depth at all).
- No shadows, reflections or skybox: the spheres are shaded by two lights only.
- ``rgbd`` depth is mapped to uint8 linearly over ``depth_range = (25, 65)`` metres.
- ``info["is_success"]``: the moved agent sphere touches the target (``distance <= r0 + r1``).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_pointcloud.envs.ids import REACHER3D_ID as REACHER3D_ID  # re-exported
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
from sb3_pointcloud.pointcloud.processing import BoxCrop, GroupSampler, PointCloudProcessor

ensure_headless_gl()
import mujoco  # noqa: E402  (after choosing the GL backend)

WORKSPACE = 10.0
CROP = 12.5  # workspace + largest radius
NUM_POINTS = 128  # the paper's points per cloud

REACHER3D_XML = """
<mujoco model="reacher3d">
  <visual>
    <headlight ambient="0.25 0.25 0.25" diffuse="0.35 0.35 0.35" specular="0 0 0"/>
    <quality offsamples="0"/>
    <map znear="0.05" zfar="5"/>
  </visual>
  <statistic extent="50" center="0 0 0"/>
  <worldbody>
    <light directional="true" pos="0 0 30" dir="-0.3 0.4 -1" diffuse="0.6 0.6 0.6" castshadow="false"/>
    <geom name="floor" type="plane" pos="0 0 -13" size="60 60 1" rgba="0.55 0.55 0.6 1"/>
    <camera name="fixed" pos="10.246 -42.485 12.994" xyaxes="0.9578 0.2873 0 -0.1028 0.3427 0.9338"
            fovy="45"/>
    <body name="agent" mocap="true" pos="0 0 0">
      <geom name="agent" type="sphere" size="1" rgba="0.9 0.1 0.1 1" contype="0" conaffinity="0"/>
    </body>
    <body name="target" mocap="true" pos="5 0 0">
      <geom name="target" type="sphere" size="1" rgba="0.1 0.8 0.1 1" contype="0" conaffinity="0"/>
    </body>
  </worldbody>
</mujoco>
"""


class Reacher3DEnv(gym.Env):
    """3D Reacher from *On the Efficacy of 3D Point Cloud Reinforcement Learning*
    (https://arxiv.org/abs/2306.06799), Sec. 3.1. One step per episode.

    Observations (``obs_mode``): ``"state"`` = ``[x0, r0, x1, r1]`` float32 (8,), ``"rgb"`` = (84, 84, 3)
    uint8, ``"rgbd"`` = (84, 84, 4) uint8. Point clouds: :func:`make_reacher3d` or
    ``gym.make("sb3_pointcloud/Reacher3D-v0")``.

    :param obs_mode: ``"state"``, ``"rgb"`` or ``"rgbd"``.
    :param image_size: square image side in pixels.
    :param radius_range: range of both sphere radii.
    :param distance_range: ``[d_min, d_max]`` of the initial distance ``||x0 - x1||``.
    :param action_scale: ``Δx = action_scale * action`` for actions in ``[-1, 1]^3``.
    :param depth_range: ``(near, far)`` metres mapped to ``0..255`` in ``rgbd`` mode.
    :param render_mode: ``"rgb_array"`` (the observation camera's image) or ``None``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(
        self,
        obs_mode: str = "state",
        image_size: int = 84,
        radius_range: tuple[float, float] = (1.0, 2.5),
        distance_range: tuple[float, float] = (5.0, 15.0),
        action_scale: float = 20.0,
        depth_range: tuple[float, float] = (25.0, 65.0),
        render_mode: str | None = None,
    ):
        self.obs_mode = check_obs_mode(obs_mode, BASE_MODES)
        if not 0 < distance_range[0] <= distance_range[1] <= 2 * np.sqrt(3) * WORKSPACE:
            raise ValueError(f"distance_range must satisfy 0 < d_min <= d_max <= 34.6, got {distance_range}")
        if not 0 < radius_range[0] <= radius_range[1]:
            raise ValueError(f"radius_range must satisfy 0 < r_min <= r_max, got {radius_range}")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"Unsupported render_mode {render_mode!r}")
        self.image_size = image_size
        self.radius_range = radius_range
        self.distance_range = distance_range
        self.action_scale = action_scale
        self.depth_range = depth_range
        self.render_mode = render_mode

        self.model = mujoco.MjModel.from_xml_string(REACHER3D_XML)
        self.data = mujoco.MjData(self.model)
        self._geoms = [
            mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, n) for n in ("agent", "target")
        ]
        self.camera = MujocoCamera(
            self.model, "fixed", image_size, image_size, shadows=False, reflections=False, skybox=False
        )
        self.action_space = spaces.Box(-1.0, 1.0, (3,), dtype=np.float32)
        if obs_mode == "state":
            self.observation_space: spaces.Space = spaces.Box(-np.inf, np.inf, (8,), dtype=np.float32)
        else:
            self.observation_space = image_space(obs_mode, image_size, image_size)
        self.agent_pos = np.zeros(3)
        self.target_pos = np.zeros(3)
        self.radii = np.ones(2)
        self._initial_distance = 0.0
        self._frames: list[CameraFrame] | None = None

    def _sample_positions(self) -> tuple[np.ndarray, np.ndarray]:
        d_min, d_max = self.distance_range
        for _ in range(10_000):
            x0, x1 = self.np_random.uniform(-WORKSPACE, WORKSPACE, size=(2, 3))
            if d_min <= np.linalg.norm(x1 - x0) <= d_max:
                return x0, x1
        raise RuntimeError(f"Could not sample positions with distance in {self.distance_range}")

    def _update_scene(self) -> None:
        for geom, radius in zip(self._geoms, self.radii, strict=True):
            self.model.geom_size[geom, 0] = self.model.geom_rbound[geom] = radius
        self.data.mocap_pos[0], self.data.mocap_pos[1] = self.agent_pos, self.target_pos
        mujoco.mj_forward(self.model, self.data)
        self._frames = None

    def _observation(self) -> np.ndarray:
        if self.obs_mode == "state":
            return np.concatenate(
                [self.agent_pos, self.radii[:1], self.target_pos, self.radii[1:]], dtype=np.float32
            )
        return frame_to_image(self.render_camera_frames()[0], self.obs_mode, self.depth_range)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.agent_pos, self.target_pos = self._sample_positions()
        self.radii = self.np_random.uniform(*self.radius_range, size=2)
        self._initial_distance = float(np.linalg.norm(self.target_pos - self.agent_pos))
        self._update_scene()
        return self._observation(), {"initial_distance": self._initial_distance}

    def _move_agent(self, action) -> dict[str, Any]:
        """Move the agent by ``action_scale * action``; the info of the step (``distance`` to the target)."""
        delta = self.action_scale * np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        self.agent_pos = self.agent_pos + delta
        distance = float(np.linalg.norm(self.target_pos - self.agent_pos))
        return {
            "distance": distance,
            "initial_distance": self._initial_distance,
            "is_success": distance <= float(self.radii.sum()),
        }

    def step(self, action):
        info = self._move_agent(action)
        self._update_scene()
        return self._observation(), -info["distance"], True, False, info

    def render_camera_frames(self) -> list[CameraFrame]:
        """The fixed camera's RGB-D frame of the current state (cached until the next reset / step)."""
        if self._frames is None:
            self._frames = [self.camera.render(self.data)]
        return self._frames

    def render(self) -> np.ndarray | None:  # type: ignore[override]
        if self.render_mode == "rgb_array":
            return self.render_camera_frames()[0].rgb.copy()
        return None

    def close(self) -> None:
        self.camera.close()


def reacher3d_processor(num_points: int = NUM_POINTS) -> PointCloudProcessor:
    """Paper post-processing for 3D Reacher: drop the background, uniformly sample ``num_points``."""
    return PointCloudProcessor(GroupSampler({"agent": num_points}), steps=[BoxCrop([-CROP] * 3, [CROP] * 3)])


def make_reacher3d(
    obs_mode: str = "pointcloud",
    frame_stack: int = 1,
    num_points: int | None = None,
    include_state: bool = False,
    **kwargs: Any,
) -> gym.Env:
    """3D Reacher in any observation mode (the entry point of ``sb3_pointcloud/Reacher3D-v0``).

    :param obs_mode: ``"state"``, ``"rgb"``, ``"rgbd"`` or ``"pointcloud"`` (``(num_points, 6)`` xyz + rgb).
    :param frame_stack: frames to stack (clouds along the points axis, images along channels).
    :param num_points: points per cloud (``None``: the paper's 128); point-cloud mode only.
    :param include_state: ``pointcloud`` mode: ``Dict(points, state)`` observations.
    :param kwargs: passed to :class:`Reacher3DEnv`.
    """
    check_obs_mode(obs_mode)
    check_num_points(num_points, obs_mode)
    env = Reacher3DEnv(obs_mode="state" if obs_mode == "pointcloud" else obs_mode, **kwargs)
    processor = (
        reacher3d_processor(NUM_POINTS if num_points is None else num_points)
        if obs_mode == "pointcloud"
        else None
    )
    return wrap_observation(env, obs_mode, processor, frame_stack, include_state)


def _default_num_points(env_kwargs: dict[str, Any]) -> int:
    return NUM_POINTS


#: What ``num_points=None`` resolves to (read by the Optuna sampler, :mod:`sb3_pointcloud.zoo`).
make_reacher3d.default_num_points = _default_num_points  # type: ignore[attr-defined]
