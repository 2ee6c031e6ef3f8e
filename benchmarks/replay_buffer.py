"""Replay-buffer benchmark: bytes per transition and sample time of PointCloudReplayBuffer vs SB3.

Fills both buffers with the same synthetic episodes (point frame stacking: a reset stack holds ``k``
copies of the first frame, each step drops the oldest frame), then times ``sample(batch)``.

Usage::

    OMP_NUM_THREADS=1 python benchmarks/replay_buffer.py [--size 2000] [--points 1200] [--device cuda]

The ``x (speed-up)`` columns are SB3's median sample time over ours (> 1: ours is faster).
"""

from __future__ import annotations

import argparse
import gc
import time
from collections import deque

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import DictReplayBuffer, ReplayBuffer

from sb3_pointcloud.common.buffers import PointCloudReplayBuffer
from sb3_pointcloud.common.point_decoding import numba_available
from sb3_pointcloud.pointcloud.layout import PointCloudBox, PointCloudLayout


def _stack(frames: list[np.ndarray]) -> np.ndarray:
    k, n = len(frames), frames[0].shape[0]
    if k == 1:
        return frames[0]
    ids = np.repeat(np.eye(k, dtype=np.float32), n, axis=0)
    return np.concatenate([np.concatenate(frames), ids], axis=1)


def _nbytes_per_transition(buffer: ReplayBuffer) -> float:
    if isinstance(buffer, PointCloudReplayBuffer):
        return buffer.nbytes_per_transition
    arrays = [buffer.actions, buffer.rewards, buffer.dones, buffer.timeouts]
    for obs in (buffer.observations, buffer.next_observations):
        arrays += list(obs.values()) if isinstance(obs, dict) else [obs]
    return sum(a.nbytes for a in arrays) / (buffer.buffer_size * buffer.n_envs)


def _fill(
    buffers: list[ReplayBuffer], layout: PointCloudLayout, steps: int, state_dim: int, episode: int
) -> None:
    rng = np.random.default_rng(0)
    k, n = layout.frame_stack, layout.points_per_frame

    def frame() -> np.ndarray:
        f = rng.random((n, 6), dtype=np.float32)
        f[:, :3] = rng.normal(0, 2, (n, 3))
        return f

    def obs_of(frames: deque, state: np.ndarray):
        points = _stack(list(frames))[None]
        return {"points": points, "state": state[None]} if state_dim else points

    frames = deque([frame()] * k, maxlen=k)
    state = rng.normal(size=state_dim).astype(np.float32)
    obs = obs_of(frames, state)
    for t in range(steps):
        frames.append(frame())
        state = rng.normal(size=state_dim).astype(np.float32)
        next_obs = obs_of(frames, state)
        done = (t + 1) % episode == 0
        infos = [{"TimeLimit.truncated": done and (t // episode) % 2 == 0}]
        action, reward = rng.uniform(-1, 1, (1, 6)).astype(np.float32), rng.normal(size=1)
        for buffer in buffers:
            buffer.add(obs, next_obs, action, reward, np.array([done]), infos)
        if done:
            frames = deque([frame()] * k, maxlen=k)
            obs = obs_of(frames, state)
        else:
            obs = next_obs


def _time_samples(buffers: list[ReplayBuffer], batch: int, repeats: int) -> list[float]:
    """Median sample time of each buffer, calls interleaved so that both see the same machine load."""
    times: list[list[float]] = [[] for _ in buffers]
    np.random.seed(0)
    for buffer in buffers:
        buffer.sample(batch)  # warm-up
    for _ in range(repeats):
        for buffer, buffer_times in zip(buffers, times, strict=True):
            start = time.perf_counter()
            buffer.sample(batch)
            if buffer.device.type == "cuda":
                th.cuda.synchronize()
            buffer_times.append(time.perf_counter() - start)
    return [float(np.median(t)) for t in times]


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--size", type=int, default=2000, help="transitions added (= buffer capacity)")
    parser.add_argument("--points", type=int, default=1200, help="points per frame (xyz + rgb)")
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=50, help="samples timed (median reported)")
    parser.add_argument("--state-dim", type=int, default=32, help="Dict 'state' size of the Dict configs")
    parser.add_argument("--episode", type=int, default=100, help="episode length of the synthetic data")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--device", default="cpu", help="device of the sampled tensors (e.g. cuda)")
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    decoder = "numba" if numba_available() and args.device == "cpu" else f"torch on {args.device}"

    action_space = spaces.Box(-1, 1, (6,), np.float32)
    rows = []
    for frame_stack in (1, 3):
        for state_dim in (0, args.state_dim):
            layout = PointCloudLayout(("x", "y", "z", "r", "g", "b"), args.points, frame_stack)
            points = PointCloudBox(layout)
            space = (
                spaces.Dict(
                    {"points": points, "state": spaces.Box(-np.inf, np.inf, (state_dim,), np.float32)}
                )
                if state_dim
                else points
            )
            ref_cls = DictReplayBuffer if state_dim else ReplayBuffer
            buffers = [
                ref_cls(args.size, space, action_space, args.device),  # type: ignore[arg-type]
                PointCloudReplayBuffer(args.size, space, action_space, args.device),
            ]
            _fill(buffers, layout, args.size, state_dim, args.episode)
            kind = f"Dict(state {state_dim})" if state_dim else "Box"
            name = f"{kind} k={frame_stack} {layout.num_points}x{layout.num_channels}"
            times = _time_samples(buffers, args.batch, args.repeats)
            rows.append((name, [_nbytes_per_transition(b) for b in buffers], times))
            del buffers
            gc.collect()

    print(
        f"\n{args.size} transitions, {args.points} points/frame (xyz+rgb), batch {args.batch}, device "
        f"{args.device}, median of {args.repeats} samples, {th.get_num_threads()} torch thread(s), "
        f"episodes of {args.episode} steps. SB3: ReplayBuffer (Box) / DictReplayBuffer (Dict); "
        f"ours: PointCloudReplayBuffer ({decoder})"
    )
    header = f"{'config':<26} {'SB3 B/tr':>9} {'ours B/tr':>17} {'SB3 ms':>7} {'ours ms':>15}"
    print(header)
    print("-" * len(header))
    for name, (ref_b, our_b), (ref_t, our_t) in rows:
        print(
            f"{name:<26} {ref_b:>9.0f} {our_b:>8.0f} ({our_b / ref_b:>5.1%}) "
            f"{ref_t * 1e3:>7.2f} {our_t * 1e3:>7.2f} ({ref_t / our_t:>4.2f}x)"
        )


if __name__ == "__main__":
    main()
