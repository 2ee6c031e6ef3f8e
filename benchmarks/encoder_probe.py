"""How well each encoder's features carry Reacher3D's agent-to-target offset, learned supervised.

``python benchmarks/encoder_probe.py --samples 3000 --steps 1500``

A diagnostic for issue 25's Reacher3D regression (DrQ PointPatch ST 2.90 m against DrQ PointNet's 2.15 m
after 3000 RL steps): is the encoder unable to represent where the target is relative to the agent, or is
it something of the RL loop? Clouds of ``--samples`` Reacher3D resets (the experiments' CPU camera,
42 x 42; 128 points, padded by repetition) are labelled with ``target - agent`` (metres). Each encoder, with
the experiments' kwargs and ``features_dim=128``, plus a ReLU-MLP head (256) regresses the offset from the
cloud with Adam (``--lr``; DrQ's Reacher3D runs use 1e-3), batch 32, for ``--steps`` steps; the test RMSE
over a held-out sixth of the clouds is printed every third of the run. The bandit's return is minus the
distance left, so an encoder whose offset RMSE is ``r`` metres lets a perfect actor end ~``r`` from the
target.

``--frames K`` (K >= 2) probes MovingReacher3D instead, with K stacked frames, as issue 25's task asks: the
label is the last seen target's offset from the agent *and* the target's velocity (6 numbers), and what is
printed is the test RMSE of their sum, the goal's offset ``goal - agent`` that the bandit's best action
moves by, then of the velocity alone (which no single frame holds), over all test clouds and over those in
which both spheres have points in every frame (in the others one sphere hides the other, or the target is
out of view, in some frame, and the velocity is not in the cloud: those few clouds, ~0.5%, alone cost
~0.26 m of the all-clouds RMSE). A line above the curves gives these bounds and the velocity RMSE of
``benchmarks/geometric_floor.py``'s sphere fits and of the target's colour centroid (not learned) on the
observable test clouds. The encoders
are one-hot PointNet and PointPatch ST with the temporal experiment's kwargs (``--encoders`` adds the other
temporal encoders: late fusion, motion, keypoints).

``--critic`` probes what DrQ's critic learns instead: the encoder and a Q head (features and action ->
256 -> 256 -> 1) regress the bandit's reward ``-||offset - 20 a||`` of uniform random actions (the episode
ends after one step, so that reward is the critic's TD target), and what is printed is the distance left by
the best of 1024 fixed random actions under the learned Q, over the held-out clouds (the candidates alone
limit it to roughly 1-2 m).

Paper: https://arxiv.org/abs/2306.06799; PointPatchRL: https://arxiv.org/abs/2410.18800
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np
import torch as th

from sb3_pointcloud.common.extractors import get_extractor_class
from sb3_pointcloud.envs.moving_reacher3d import make_moving_reacher3d
from sb3_pointcloud.envs.reacher3d import make_reacher3d
from sb3_pointcloud.experiments.configs import REACHER3D_CPU_ENV_KWARGS, TEMPORAL_ENCODER_KWARGS
from sb3_pointcloud.pointcloud.layout import default_layout

# appended, not prepended: first on sys.path, our envs.py would shadow tests/envs.py
sys.path.append(os.path.dirname(os.path.abspath(__file__)))
from geometric_floor import sphere_centre  # a sibling benchmark (benchmarks/ on sys.path above)

#: Reacher3D's ``action_scale``: an action moves the agent by 20 * a metres
ACTION_SCALE = 20.0
#: The encoders of the ``reacher3d`` / ``temporal`` experiments' Reacher3D agents
ENCODERS = {
    "pointnet": dict(mlp_dims=[32, 64, 128]),
    "pointpatch_st": TEMPORAL_ENCODER_KWARGS["pointpatch_st"],
    "pointnet_late": dict(mlp_dims=[32, 64, 128]),
    "pointnet_motion": dict(mlp_dims=[32, 64, 128]),
    "pointnet_keypoints": dict(mlp_dims=[32, 64, 128]),
}


def make_env(frames: int | None) -> Any:
    """Reacher3D (``frames=None``) or MovingReacher3D with ``frames`` stacked, the experiments' CPU camera."""
    if frames is None:
        return make_reacher3d("pointcloud", **REACHER3D_CPU_ENV_KWARGS)
    return make_moving_reacher3d("pointcloud", frame_stack=frames, **REACHER3D_CPU_ENV_KWARGS)


class ProbeData(NamedTuple):
    """The probe's clouds and labels (see :func:`offsets_dataset`)."""

    clouds: th.Tensor
    offsets: th.Tensor
    #: distinct points per cloud
    distinct: np.ndarray
    space: Any
    #: ``(S,)`` bool: both spheres have points in every frame (else the label cannot be read from the cloud)
    observable: np.ndarray
    #: ``(S, 3)``: the velocity of ``benchmarks/geometric_floor.py``'s sphere fits (NaN where hidden)
    geometric_velocity: np.ndarray
    #: ``(S, 3)``: the velocity of the target's centroid (its points found by colour; NaN where hidden)
    centroid_velocity: np.ndarray


def offsets_dataset(samples: int, frames: int | None = None) -> ProbeData:
    """Clouds ``(S, N, C)`` and labels in metres. Reacher3D: ``target - agent`` ``(S, 3)``; MovingReacher3D:
    ``[last seen target - agent, velocity]`` ``(S, 6)``, whose two halves sum to ``goal - agent``."""
    env = make_env(frames)
    layout = default_layout(env.observation_space)
    radius_range = env.get_wrapper_attr("radius_range")
    clouds, offsets, observable, geometric, centroids = [], [], [], [], []
    for seed in range(samples):
        obs, _ = env.reset(seed=seed)
        clouds.append(obs)
        task = env.unwrapped
        if frames is None:
            offsets.append(task.target_pos - task.agent_pos)
        else:
            last_seen = task.seen_target_positions()[-1]
            offsets.append(np.concatenate([last_seen - task.agent_pos, task.goal - last_seen]))
        per_frame = obs.reshape(layout.frame_stack, layout.points_per_frame, -1)
        is_agent = per_frame[..., layout.index("r")] > per_frame[..., layout.index("g")]
        observable.append(bool(is_agent.any(axis=1).all() and (~is_agent).any(axis=1).all()))
        centres = [
            sphere_centre(f[~a, :3], radius_range)[0] for f, a in zip(per_frame, is_agent, strict=True)
        ]
        geometric.append(centres[-1] - centres[-2] if len(centres) > 1 else np.zeros(3))
        means = [  # of the distinct points (padding repeats some)
            np.unique(f[~a, :3], axis=0).mean(axis=0) if (~a).any() else np.full(3, np.nan)
            for f, a in zip(per_frame, is_agent, strict=True)
        ]
        centroids.append(means[-1] - means[-2] if len(means) > 1 else np.zeros(3))
    space = env.observation_space
    env.close()
    return ProbeData(
        th.as_tensor(np.array(clouds)),
        th.as_tensor(np.array(offsets, np.float32)),
        np.array([len(np.unique(c, axis=0)) for c in clouds]),
        space,
        np.array(observable),
        np.array(geometric),
        np.array(centroids),
    )


def rms_norm(error: th.Tensor) -> float:
    """Root mean square of the rows' Euclidean norms (metres)."""
    return float(error.square().sum(dim=-1).mean().sqrt())


def fit(
    name: str,
    make_head: Callable[[], th.nn.Module],
    loss: Callable[[th.nn.Module, th.nn.Module, th.Tensor, th.Generator], th.Tensor],
    evaluate: Callable[[th.nn.Module, th.nn.Module, int], Any],
    clouds: th.Tensor,
    steps: int,
    lr: float,
    space: Any,
) -> list[Any]:
    """Train encoder ``name`` (its experiment kwargs, 128 features) and ``make_head()`` with Adam, batch 32
    of the training clouds (all but the first sixth) per step; ``evaluate(encoder, head, n_test)`` on the
    held-out first sixth after each third of ``steps``."""
    th.manual_seed(0)
    encoder = get_extractor_class(name)(space, 128, **ENCODERS[name])
    head = make_head()
    optimizer = th.optim.Adam([*encoder.parameters(), *head.parameters()], lr=lr)
    n_test = max(1, len(clouds) // 6)
    generator = th.Generator().manual_seed(0)
    curve = []
    for step in range(1, steps + 1):
        batch = th.randint(n_test, len(clouds), (32,), generator=generator)
        value = loss(encoder, head, batch, generator)
        optimizer.zero_grad()
        value.backward()
        optimizer.step()
        if step % max(1, steps // 3) == 0 or step == steps:
            with th.no_grad():
                curve.append(evaluate(encoder, head, n_test))
    return curve


def probe(
    name: str, clouds: th.Tensor, offsets: th.Tensor, steps: int, lr: float, space: Any, observable: th.Tensor
) -> list[Any]:
    """Test RMSE (m) of the offset after each third of ``steps`` supervised steps (MovingReacher3D: of the
    goal's offset, of the velocity and of the velocity over the ``observable`` test clouds)."""
    scale = 10.0  # offsets are up to 15 m: regress them in units of 10 m

    def make_head() -> th.nn.Module:
        return th.nn.Sequential(
            th.nn.ReLU(), th.nn.Linear(128, 256), th.nn.ReLU(), th.nn.Linear(256, offsets.shape[1])
        )

    def loss(encoder: th.nn.Module, head: th.nn.Module, batch: th.Tensor, _: th.Generator) -> th.Tensor:
        return (head(encoder(clouds[batch])) - offsets[batch] / scale).square().mean()

    def rmse(encoder: th.nn.Module, head: th.nn.Module, n_test: int) -> float | tuple[float, float]:
        error = head(encoder(clouds[:n_test])) * scale - offsets[:n_test]
        if error.shape[1] == 3:
            return rms_norm(error)
        # MovingReacher3D: the goal's offset (the two halves summed), the velocity alone, and the velocity
        # where the target is seen in every frame (elsewhere no encoder can read it)
        velocity = error[:, 3:]
        return rms_norm(error[:, :3] + velocity), rms_norm(velocity), rms_norm(velocity[observable[:n_test]])

    return fit(name, make_head, loss, rmse, clouds, steps, lr, space)


def probe_critic(
    name: str, clouds: th.Tensor, offsets: th.Tensor, steps: int, lr: float, space: Any
) -> list[float]:
    """Distance (m) left by the learned Q's best of 1024 random actions, after each third of ``steps``."""
    candidates = th.rand(1024, 3, generator=th.Generator().manual_seed(1)) * 2 - 1

    def make_head() -> th.nn.Module:  # Q(features, action)
        return th.nn.Sequential(
            th.nn.Linear(128 + 3, 256),
            th.nn.ReLU(),
            th.nn.Linear(256, 256),
            th.nn.ReLU(),
            th.nn.Linear(256, 1),
        )

    def loss(
        encoder: th.nn.Module, q_head: th.nn.Module, batch: th.Tensor, generator: th.Generator
    ) -> th.Tensor:
        actions = th.rand(32, 3, generator=generator) * 2 - 1
        reward = -(offsets[batch] - ACTION_SCALE * actions).norm(dim=-1, keepdim=True)
        return (q_head(th.cat([encoder(clouds[batch]), actions], dim=-1)) - reward).square().mean()

    def distance_left(encoder: th.nn.Module, q_head: th.nn.Module, n_test: int) -> float:
        features = encoder(clouds[:n_test])  # (T, 128) against (1024, 3) candidates
        pairs = th.cat(
            [features[:, None].expand(-1, len(candidates), -1), candidates.expand(n_test, -1, -1)], -1
        )
        best = candidates[q_head(pairs).squeeze(-1).argmax(dim=1)]
        return float((offsets[:n_test] - ACTION_SCALE * best).norm(dim=-1).mean())

    return fit(name, make_head, loss, distance_left, clouds, steps, lr, space)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--samples", type=int, default=3000)
    parser.add_argument("--steps", type=int, default=1500)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument(
        "--encoders", default="pointnet,pointpatch_st", help=f"comma-separated, of {list(ENCODERS)}"
    )
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--critic", action="store_true", help="probe a Q head on random actions instead")
    parser.add_argument(
        "--frames", type=int, default=None, help="MovingReacher3D with this many frames (>= 2) instead"
    )
    args = parser.parse_args(argv)
    if args.frames is not None and (args.frames < 2 or args.critic):
        parser.error("--frames needs at least 2 frames (one holds no velocity) and excludes --critic")
    th.set_num_threads(args.threads)
    data = offsets_dataset(args.samples, args.frames)
    clouds, offsets, space = data.clouds, data.offsets, data.space
    task = "Reacher3D offsets" if args.frames is None else f"MovingReacher3D, {args.frames} frames"
    what = (
        "test RMSE (m)"
        if args.frames is None
        else "test RMSE (m) of the goal's offset / of the velocity / of the velocity where observable"
    )
    print(
        f"{task}, {args.samples} clouds (distinct points per cloud: median "
        f"{np.median(data.distinct):.0f}, min {data.distinct.min()}), {args.steps} steps at lr {args.lr:g}, "
        + ("distance left by the critic's best action (m)" if args.critic else what)
        + " after each third:",
        flush=True,
    )
    n_test = max(1, len(clouds) // 6)
    test_observable = data.observable[:n_test]
    if args.frames is not None:
        # the data's own bounds: the sphere fits' velocity, and what the hidden clouds alone cost
        truth = offsets[:n_test, 3:].numpy()[test_observable]

        def rmse_of(velocity: np.ndarray) -> float:
            return float(np.sqrt(np.square(velocity[:n_test][test_observable] - truth).sum(axis=1).mean()))

        hidden = offsets[:n_test, 3:][~th.as_tensor(test_observable)]
        floor = (hidden.square().sum() / n_test).sqrt().item()
        print(
            f"  {(~test_observable).sum()} of {n_test} test clouds miss a sphere in some frame; predicting "
            f"zero velocity there alone costs {floor:.2f} m of velocity RMSE. Not learned, where "
            f"observable: velocity RMSE {rmse_of(data.geometric_velocity):.2f} m from sphere fits "
            f"(benchmarks/geometric_floor.py), {rmse_of(data.centroid_velocity):.2f} m from the target's "
            "colour centroid",
            flush=True,
        )
    for name in args.encoders.split(","):
        start = time.perf_counter()
        if args.critic:
            rmse = probe_critic(name, clouds, offsets, args.steps, args.lr, space)
        else:
            rmse = probe(name, clouds, offsets, args.steps, args.lr, space, th.as_tensor(data.observable))
        curve = " ".join(
            " / ".join(f"{x:4.2f}" for x in v) if isinstance(v, tuple) else f"{v:5.2f}" for v in rmse
        )
        print(f"  {name:<20}{curve}   ({time.perf_counter() - start:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
