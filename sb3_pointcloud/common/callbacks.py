"""Callbacks: point-cloud observations in TensorBoard.

:class:`PointCloudTensorboardCallback` adds a point cloud (TensorBoard's mesh plugin, "Mesh" tab) next to
SB3's usual scalars, written with the ``SummaryWriter`` of SB3's own TensorBoard output
(``model = SAC(..., tensorboard_log="runs")``). It is off unless passed to ``learn``:

.. code-block:: python

    from sb3_pointcloud.common.callbacks import PointCloudTensorboardCallback

    model.learn(100_000, callback=PointCloudTensorboardCallback(log_freq=5000, color="frame"))
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import TensorBoardOutputFormat

from sb3_pointcloud.pointcloud.colors import frame_colors, group_colors, height_colors
from sb3_pointcloud.pointcloud.layout import POINTS_KEY, PointCloudLayout, default_layout

__all__ = ["PointCloudTensorboardCallback"]
COLOR_MODES = ("rgb", "group", "frame")
SOURCES = ("new_obs", "replay_buffer")


class PointCloudTensorboardCallback(BaseCallback):
    """Every ``log_freq`` calls (environment steps of the ``VecEnv``), log one observed point cloud to
    TensorBoard with ``SummaryWriter.add_mesh`` (vertices and uint8 colours), at ``global_step =
    num_timesteps``.

    The writer is the one of SB3's :class:`~stable_baselines3.common.logger.TensorBoardOutputFormat`
    (set ``tensorboard_log`` on the model); without one, a ``SummaryWriter`` in ``log_dir`` is used, and
    with neither the callback warns once and does nothing. Cost: one observation, subsampled to
    ``max_points``, every ``log_freq`` steps.

    TensorBoard's viewer is y-up while our clouds are z-up: with ``z_up=True`` vertices are written as
    ``(x, z, -y)`` so the ground is horizontal in the "Mesh" tab.

    :param log_freq: log every ``log_freq`` calls of ``_on_step``.
    :param max_points: at most this many points (uniformly subsampled with the callback's own generator).
    :param source: ``"new_obs"`` (the latest observation of env ``env_index``, ``self.locals["new_obs"]``)
        or ``"replay_buffer"`` (a random stored observation; the global numpy RNG is left untouched).
    :param color: ``"rgb"`` (the points' colours, or height without rgb), ``"group"`` (from ``seg_*``
        channels, see :mod:`sb3_pointcloud.viz.colors`; rgb without them) or ``"frame"`` (frame ids of
        a stacked cloud).
    :param tag: TensorBoard tag.
    :param env_index: which env of the ``VecEnv`` to show (``"new_obs"``).
    :param z_up: convert z-up coordinates to TensorBoard's y-up.
    :param config_dict: three.js configuration passed to ``add_mesh``, e.g.
        ``{"material": {"cls": "PointsMaterial", "size": 0.05}}`` (point size in scene units).
    :param log_dir: folder for a ``SummaryWriter`` of its own when the model has no TensorBoard output.
    :param seed: seed of the subsampling generator.
    :param verbose: verbosity level.
    """

    def __init__(
        self,
        log_freq: int = 1000,
        max_points: int = 2048,
        source: str = "new_obs",
        color: str = "rgb",
        tag: str = "observation/point_cloud",
        env_index: int = 0,
        z_up: bool = True,
        config_dict: dict[str, Any] | None = None,
        log_dir: str | None = None,
        seed: int | None = 0,
        verbose: int = 0,
    ):
        super().__init__(verbose)
        if log_freq < 1 or max_points < 1:
            raise ValueError(f"log_freq and max_points must be positive, got {log_freq}, {max_points}")
        if source not in SOURCES:
            raise ValueError(f"Unknown source {source!r}; expected one of {SOURCES}")
        if color not in COLOR_MODES:
            raise ValueError(f"Unknown color {color!r}; expected one of {COLOR_MODES}")
        self.log_freq, self.max_points, self.source, self.color = log_freq, max_points, source, color
        self.tag, self.env_index, self.z_up, self.config_dict = tag, env_index, z_up, config_dict
        self.log_dir = log_dir
        self.num_logged = 0
        self._rng = np.random.default_rng(seed)
        self._writer: Any = None
        self._own_writer = False
        self.layout: PointCloudLayout | None = None

    def _init_callback(self) -> None:
        for output in self.logger.output_formats:
            if isinstance(output, TensorBoardOutputFormat):
                self._writer = output.writer
        if self._writer is None and self.log_dir is not None:
            from torch.utils.tensorboard import SummaryWriter

            self._writer, self._own_writer = SummaryWriter(self.log_dir), True
        if self._writer is None:
            warnings.warn(
                "PointCloudTensorboardCallback: the model has no TensorBoard output (pass tensorboard_log= "
                "to the model, or log_dir= to the callback); no point cloud will be logged",
                UserWarning,
            )
        try:
            self.layout = default_layout(self.model.observation_space)
        except ValueError:
            warnings.warn(
                f"PointCloudTensorboardCallback: {self.model.observation_space} is not a point-cloud "
                "observation space; nothing will be logged",
                UserWarning,
            )
            self._writer = None

    def _observation(self) -> np.ndarray | None:
        """``(P, C)`` points of the observation to log, or ``None``."""
        if self.source == "replay_buffer":
            buffer = getattr(self.model, "replay_buffer", None)
            size = 0 if buffer is None else buffer.size()
            if size == 0:
                return None
            index = np.array([self._rng.integers(size)])
            state = np.random.get_state()  # SB3 draws the env index with the global RNG
            try:
                obs: Any = buffer._get_samples(index).observations  # type: ignore[union-attr]
            finally:
                np.random.set_state(state)
            points = obs[POINTS_KEY] if isinstance(obs, dict) else obs
            return points[0].cpu().numpy() if isinstance(points, th.Tensor) else np.asarray(points[0])
        obs = self.locals.get("new_obs")
        if obs is None:
            return None
        points = obs[POINTS_KEY] if isinstance(obs, dict) else obs
        return np.asarray(points[min(self.env_index, len(points) - 1)])

    def colors(self, points: np.ndarray) -> np.ndarray:
        """``(P, 3)`` colours in [0, 1] of ``points`` (rows of the model's observation layout)."""
        layout = self.layout
        assert layout is not None
        if self.color == "group":
            seg = [i for i, name in enumerate(layout.channel_names) if name.startswith("seg_")]
            if seg:
                onehot = points[:, seg]
                groups = np.where(onehot.max(axis=1) > 0.5, np.argmax(onehot, axis=1), -1)
                names = [layout.channel_names[i][4:] for i in seg]
                return group_colors(groups, names)
        if self.color == "frame" and layout.frame_id_slice is not None:
            return frame_colors(np.argmax(points[:, layout.frame_id_slice], axis=1), layout.frame_stack)
        rgb = layout.rgb_slice
        return np.clip(points[:, rgb], 0.0, 1.0) if rgb is not None else height_colors(points[:, :3])

    def log_points(self, points: np.ndarray) -> None:
        """Write ``points`` ``(P, C)`` (subsampled to ``max_points``) to TensorBoard now."""
        if len(points) > self.max_points:
            points = points[np.sort(self._rng.choice(len(points), self.max_points, replace=False))]
        xyz = np.asarray(points[:, :3], dtype=np.float32)
        vertices = np.stack([xyz[:, 0], xyz[:, 2], -xyz[:, 1]], axis=1) if self.z_up else xyz
        colors = np.round(self.colors(points) * 255).astype(np.uint8)
        self._writer.add_mesh(
            self.tag,
            vertices=th.from_numpy(np.ascontiguousarray(vertices))[None],
            colors=th.from_numpy(colors)[None],
            config_dict=self.config_dict,
            global_step=self.num_timesteps,
        )
        self._writer.flush()
        self.num_logged += 1

    def _on_step(self) -> bool:
        if self._writer is None or self.n_calls % self.log_freq != 0:
            return True
        points = self._observation()
        if points is not None and points.ndim == 2:
            self.log_points(points)
        return True

    def _on_training_end(self) -> None:
        if self._own_writer and self._writer is not None:
            self._writer.close()
