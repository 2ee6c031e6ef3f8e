"""Look at what a point-cloud agent sees: one PNG per step (camera images beside the processed cloud).

.. code-block:: bash

    python -m sb3_pointcloud.viz sb3_pointcloud/Reacher3D-v0 --steps 20 --color group --gif
    python -m sb3_pointcloud.viz sb3_pointcloud/dmc-cheetah-run-v0 --color rgb --out viz_output/cheetah
    python -m sb3_pointcloud.viz sb3_pointcloud/Reacher3D-v0 --model logs/drq_pc/best_model.zip --algo drq

Random actions by default, a trained model's (deterministic) actions with ``--model``. Episodes that end
before ``--steps`` are reset and continued. Groups (``--color group``) come from the ``seg_*`` one-hot
channels where the observation has them, else from the env's own
:class:`~sb3_pointcloud.common.wrappers.PointCloudObservation` processor, re-run on the same camera
frames and matched point by point to the observation. Envs whose observation is not a cloud
(``obs_mode="rgb"`` ...) but that offer ``render_camera_frames()`` are shown with a default processor.
"""

from __future__ import annotations

import argparse
import ast
import itertools
import re
import time
from collections import deque
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from sb3_pointcloud.common.wrappers.pointcloud import PointCloudObservation
from sb3_pointcloud.pointcloud.camera import CameraFrame
from sb3_pointcloud.pointcloud.layout import POINTS_KEY, PointCloudLayout, get_layout
from sb3_pointcloud.pointcloud.processing import (
    DistanceClip,
    GroundSplit,
    GroupSampler,
    PointCloud,
    PointCloudProcessor,
)
from sb3_pointcloud.registry import make_env, register_all
from sb3_pointcloud.viz.render import (
    COLOR_MODES,
    DEFAULT_VIEWS,
    UNKNOWN_GROUP,
    PointCloudFigure,
    frame_colors,
    group_color,
    group_colors,
    height_colors,
    save_gif,
    save_png,
)


def find_wrapper(env: gym.Env, cls: type) -> Any:
    """The outermost wrapper of type ``cls`` in ``env``'s wrapper chain (``env`` included), or ``None``."""
    current: Any = env
    while current is not None:
        if isinstance(current, cls):
            return current
        current = getattr(current, "env", None)
    return None


def match_groups(xyz: np.ndarray, cloud: PointCloud, processor: PointCloudProcessor) -> np.ndarray:
    """Group index (into ``cloud.group_names``) of each observed point ``xyz`` ``(P, 3)``, found by exact
    match with the filtered (unsampled) ``cloud`` of the same frames; ``-1`` where no point matches.

    Sampled points are copies of filtered points (in the processor's coordinate frame), so the match is
    exact for deterministic renderers.
    """
    source = cloud.xyz
    if processor.frame == "camera_xy" and len(source):
        source = source - np.array([*cloud.camera_positions[0, :2], 0.0], dtype=np.float32)
    groups = np.full(len(xyz), -1, dtype=np.int64)
    if len(source) == 0 or len(xyz) == 0:
        return groups
    void = np.dtype((np.void, 12))
    keys = np.ascontiguousarray(source, dtype=np.float32).view(void).ravel()
    query = np.ascontiguousarray(xyz, dtype=np.float32).view(void).ravel()
    order = np.argsort(keys, kind="stable")
    pos = np.clip(np.searchsorted(keys[order], query), 0, len(keys) - 1)
    hit = keys[order][pos] == query
    groups[hit] = cloud.groups[order[pos[hit]]]
    return groups


def default_processor(num_points: int = 2048) -> PointCloudProcessor:
    """Processor for envs whose observation is not a cloud: clip at 10 m, split the ground, 3:1 points."""
    ground = num_points // 4
    return PointCloudProcessor(
        GroupSampler({"agent": num_points - ground, "ground": ground}),
        steps=[DistanceClip(10.0), GroundSplit()],
    )


class EpisodeViewer:
    """Turn an env's observations into images (:class:`~sb3_pointcloud.viz.render.PointCloudFigure`).

    Call :meth:`render` after every ``reset`` (``first=True``) and ``step`` with the observation.

    :param env: an env with a point-cloud observation and/or ``render_camera_frames()``.
    :param color: ``"rgb"``, ``"group"`` or ``"frame"`` (see :mod:`sb3_pointcloud.viz.render`).
    :param views: ``(azimuth, elevation)`` of the cloud panels.
    :param dpi: image resolution.
    :param max_cameras: at most this many camera rows.
    :param seed: seed of the sampling of the default processor (non-cloud observations).
    """

    def __init__(
        self,
        env: gym.Env,
        color: str = "rgb",
        views: Sequence[tuple[float, float]] = DEFAULT_VIEWS,
        dpi: int = 80,
        max_cameras: int = 3,
        seed: int | None = 0,
    ):
        if color not in COLOR_MODES:
            raise ValueError(f"Unknown color mode {color!r}; expected one of {COLOR_MODES}")
        self.env, self.color, self.views, self.dpi, self.max_cameras = env, color, views, dpi, max_cameras
        try:
            self._render_frames = env.get_wrapper_attr("render_camera_frames")
        except AttributeError:
            self._render_frames = None
        self.layout: PointCloudLayout | None = get_layout(env.observation_space)
        self._obs_wrapper: PointCloudObservation | None = find_wrapper(env, PointCloudObservation)
        if self.layout is None and self._render_frames is None:
            raise TypeError(
                f"{env} has neither a point-cloud observation nor render_camera_frames(): nothing to show"
            )
        self._processor = default_processor() if self.layout is None else None
        self._rng = np.random.default_rng(seed)
        self.group_names: list[str] = []
        k = self.layout.frame_stack if self.layout is not None else 1
        self._history: deque[np.ndarray] = deque(maxlen=k)
        self.figure: PointCloudFigure | None = None
        processor = self._obs_wrapper.processor if self._obs_wrapper is not None else self._processor
        clips = [s.max_distance for s in getattr(processor, "steps", ()) if isinstance(s, DistanceClip)]
        self.max_depth: float | None = min(clips) if clips else None

    def _group_ids(self, names: Sequence[str], groups: np.ndarray) -> np.ndarray:
        """Map per-step group indices into this viewer's episode-wide :attr:`group_names`."""
        for name in names:
            if name not in self.group_names:
                self.group_names.append(name)
        table = np.array([self.group_names.index(n) for n in names] + [-1], dtype=np.int64)
        return table[np.where(groups >= 0, groups, len(names))]

    def _frame_groups(self, points: np.ndarray, frames: Sequence[CameraFrame] | None) -> np.ndarray:
        """Groups of the points of the newest frame of a cloud observation."""
        assert self.layout is not None
        groups = np.full(len(points), -1, dtype=np.int64)
        if self._obs_wrapper is not None and frames:
            processor = self._obs_wrapper.processor
            cloud = processor.filter(frames)
            groups = self._group_ids(cloud.group_names, match_groups(points[:, :3], cloud, processor))
        seg = [(i, name[4:]) for i, name in enumerate(self.layout.frame_channels) if name.startswith("seg_")]
        if seg:
            names = [name for _, name in seg]
            onehot = points[:, [i for i, _ in seg]]
            has_seg = onehot.max(axis=1) > 0.5
            seg_groups = self._group_ids(names, np.argmax(onehot, axis=1))
            groups[has_seg] = seg_groups[has_seg]
        return groups

    def cloud(
        self, obs: Any, frames: Sequence[CameraFrame] | None, first: bool
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(xyz, rgb, groups)`` of what to draw for observation ``obs`` (groups into :attr:`group_names`,
        ``rgb`` may be empty)."""
        if self.layout is None:
            assert frames is not None and self._processor is not None
            out = self._processor(frames, self._rng)
            groups = self._group_ids(out.group_names, out.groups)
            return out.points[:, :3], out.points[:, 3:6], groups
        points = np.asarray(obs[POINTS_KEY] if isinstance(obs, dict) else obs, dtype=np.float32)
        n, k = self.layout.points_per_frame, self.layout.frame_stack
        newest = self._frame_groups(points[(k - 1) * n :], frames)
        if first:
            self._history.clear()
            self._history.extend([newest] * k)
        else:
            self._history.append(newest)
        rgb_slice = self.layout.rgb_slice
        rgb = points[:, rgb_slice] if rgb_slice is not None else np.zeros((len(points), 0), np.float32)
        return points[:, :3], rgb, np.concatenate(list(self._history))

    def colors(self, xyz: np.ndarray, rgb: np.ndarray, groups: np.ndarray) -> tuple[np.ndarray, dict]:
        """Point colours for the viewer's colour mode and the legend ``{label: colour}``."""
        if self.color == "group":
            names = [*self.group_names, UNKNOWN_GROUP]
            present = sorted({int(g) for g in groups}, key=lambda g: (g < 0, g))
            legend = {names[g]: group_color(names[g], self.group_names) for g in present}
            return group_colors(groups, self.group_names), legend
        if self.color == "frame":
            k = self.layout.frame_stack if self.layout is not None else 1
            n = len(xyz) // k
            ids = np.repeat(np.arange(k), n)
            colors = frame_colors(ids, k)
            return colors, {f"frame{i}": tuple(colors[i * n]) for i in range(k)}
        return (rgb if rgb.shape[1] == 3 else height_colors(xyz)), {}

    def render(self, obs: Any, first: bool = False, title: str = "") -> np.ndarray:
        """The ``(H, W, 3)`` uint8 image of the current step (``first``: right after ``reset``)."""
        frames = list(self._render_frames()) if self._render_frames is not None else None
        if self.figure is None:
            cameras = min(len(frames), self.max_cameras) if frames else 0
            self.figure = PointCloudFigure(cameras, self.views, dpi=self.dpi, max_depth=self.max_depth)
        if first:
            self.figure.reset()
        xyz, rgb, groups = self.cloud(obs, frames, first)
        colors, legend = self.colors(xyz, rgb, groups)
        self.figure.update(frames or [], xyz, colors, title, legend if legend else None)
        return self.figure.to_array()


def load_model(path: str, algo: str, env: gym.Env | None = None):
    """Load a saved ``DrQ`` (``algo="drq"``) or ``SAC`` (``"sac"``) model."""
    register_all()  # "PointCloudPolicy" on SAC / DrQ

    if algo == "drq":
        from sb3_pointcloud.drq import DrQ

        return DrQ.load(path, device="cpu")
    if algo == "sac":
        from stable_baselines3 import SAC

        return SAC.load(path, device="cpu")
    raise ValueError(f"Unknown algo {algo!r}; expected 'drq' or 'sac'")


def run_viewer(
    env_id: str | gym.Env,
    steps: int = 100,
    out: str | Path = "viz_output",
    color: str = "rgb",
    gif: bool = False,
    png: bool = True,
    model: Any = None,
    env_kwargs: dict | None = None,
    seed: int | None = 0,
    dpi: int = 80,
    fps: float = 10.0,
    views: Sequence[tuple[float, float]] = DEFAULT_VIEWS,
) -> list[Path]:
    """Reset ``env_id`` (an id or an env), take ``steps`` steps (random, or ``model.predict`` actions) and
    write ``step_XXXXX.png`` per observation (resets and final observations included) and, with ``gif``,
    all of them as one animation ``episode.gif`` into ``out``.

    :return: the paths written.
    """
    env = make_env(env_id, env_kwargs) if isinstance(env_id, str) else env_id
    name = env_id if isinstance(env_id, str) else (env.spec.id if env.spec else type(env.unwrapped).__name__)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    viewer = EpisodeViewer(env, color=color, views=views, dpi=dpi, seed=seed)
    env.action_space.seed(seed)
    written: list[Path] = []
    images: list[np.ndarray] = []
    counter = itertools.count()

    def record(obs: Any, first: bool, title: str) -> None:
        image = viewer.render(obs, first=first, title=title)
        index = next(counter)
        if png:
            path = out / f"step_{index:05d}.png"
            save_png(image, path)
            written.append(path)
        if gif:
            images.append(image)

    obs, _ = env.reset(seed=seed)
    episode, ep_step, ep_return = 0, 0, 0.0
    record(obs, True, f"{name}   episode 0   reset")
    for _ in range(steps):
        if model is not None:
            action, _ = model.predict(obs, deterministic=True)
        else:
            action = env.action_space.sample()
        obs, reward, terminated, truncated, _ = env.step(action)
        ep_step, ep_return = ep_step + 1, ep_return + float(reward)
        done = terminated or truncated
        end = " (end)" if done else ""
        record(obs, False, f"{name}   episode {episode}   step {ep_step}{end}   return {ep_return:+.3f}")
        if done:
            obs, _ = env.reset()
            episode, ep_step, ep_return = episode + 1, 0, 0.0
            record(obs, True, f"{name}   episode {episode}   reset")
    if gif:
        path = out / "episode.gif"
        save_gif(images, path, fps)
        written.append(path)
    if isinstance(env_id, str):
        env.close()
    return written


def parse_kwargs(items: Sequence[str]) -> dict[str, Any]:
    """``["k=v", ...]`` → dict, values parsed as Python literals where possible (else kept as strings)."""
    kwargs: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise argparse.ArgumentTypeError(f"Expected key=value, got {item!r}")
        try:
            kwargs[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            kwargs[key] = value
    return kwargs


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="sb3-pointcloud-view",
        description="Render an env's camera frames and processed point cloud, one PNG per step.",
    )
    parser.add_argument("env_id", help="Gymnasium id, e.g. sb3_pointcloud/Reacher3D-v0")
    parser.add_argument("--steps", type=int, default=100, help="steps to take (episodes restart)")
    parser.add_argument("--out", default=None, help="output folder (default viz_output/<env id>)")
    parser.add_argument("--color", choices=COLOR_MODES, default="rgb", help="point colours")
    parser.add_argument("--gif", action="store_true", help="also write one GIF per episode")
    parser.add_argument("--no-png", action="store_true", help="do not write the per-step PNGs")
    parser.add_argument("--model", default=None, help="a saved model (.zip) whose actions to take")
    parser.add_argument("--algo", choices=("drq", "sac"), default="drq", help="class of --model")
    parser.add_argument("--env-kwargs", nargs="*", default=[], metavar="K=V", help="gym.make kwargs")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--dpi", type=int, default=80, help="image resolution")
    parser.add_argument("--fps", type=float, default=10.0, help="GIF frame rate")
    return parser


def main(argv: Sequence[str] | None = None) -> list[Path]:
    """Command-line entry point (``python -m sb3_pointcloud.viz`` / ``sb3-pointcloud-view``)."""
    args = build_parser().parse_args(argv)
    out = args.out or str(Path("viz_output") / re.sub(r"[^A-Za-z0-9_.-]+", "_", args.env_id))
    env_kwargs = parse_kwargs(args.env_kwargs)
    env = make_env(args.env_id, env_kwargs)
    model = load_model(args.model, args.algo, env) if args.model else None
    start = time.perf_counter()
    try:
        written = run_viewer(
            env,
            steps=args.steps,
            out=out,
            color=args.color,
            gif=args.gif,
            png=not args.no_png,
            model=model,
            seed=args.seed,
            dpi=args.dpi,
            fps=args.fps,
        )
    finally:
        env.close()
    print(f"Wrote {len(written)} files to {out} in {time.perf_counter() - start:.1f} s")
    return written
