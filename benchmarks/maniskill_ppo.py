"""Steps/s of PPO with ``PointCloudPolicy`` on the batched ManiSkill3 VecEnv (ManiSkill3's PPO settings).

On a CUDA machine: ``python benchmarks/maniskill_ppo.py --num-envs 256`` (GPU simulation, rendering and
point processing batched over the scenes; what ``benchmarks/gpu_check.sh`` runs when mani-skill is there).
Without a GPU: ``python benchmarks/maniskill_ppo.py --num-envs 1 --sim-backend physx_cpu --updates 1``.
Reports env steps/s of the rollouts and of the whole PPO loop (rollouts + updates).

Paper: https://arxiv.org/abs/2306.06799
"""

from __future__ import annotations

import argparse
import time

import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecMonitor

import sb3_pointcloud  # noqa: F401  (the PointCloudPolicy alias)
from sb3_pointcloud.envs.maniskill.vec_env import ManiSkillPointCloudVecEnv


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--task", default="PickCube")
    parser.add_argument("--num-envs", type=int, default=256)
    parser.add_argument("--sim-backend", default="physx_cuda")
    parser.add_argument("--n-steps", type=int, default=50, help="steps per env and rollout (ManiSkill3: 50)")
    parser.add_argument("--updates", type=int, default=3, help="PPO iterations to time (after one warm-up)")
    args = parser.parse_args()
    device = "cuda" if th.cuda.is_available() else "cpu"
    venv = VecMonitor(
        ManiSkillPointCloudVecEnv(args.task, num_envs=args.num_envs, sim_backend=args.sim_backend, seed=0)
    )
    rollout = args.num_envs * args.n_steps
    model = PPO(
        "PointCloudPolicy",
        venv,
        n_steps=args.n_steps,
        batch_size=max(2, rollout // 32),
        n_epochs=8,
        gamma=0.8,
        gae_lambda=0.9,
        target_kl=0.1,
        device=device,
        seed=0,
    )
    model.learn(rollout)  # warm-up: allocation, kernels
    start = time.perf_counter()
    model.learn(rollout * args.updates, reset_num_timesteps=False)
    total = time.perf_counter() - start
    obs = venv.reset()
    start = time.perf_counter()
    for _ in range(args.n_steps):
        actions, _ = model.predict(obs)
        obs, _, _, _ = venv.step(actions)
    rollout_rate = rollout / (time.perf_counter() - start)
    print(
        f"PPO PointCloudPolicy on {args.task}, {args.num_envs} scenes ({args.sim_backend}, "
        f"policy on {device}): "
        f"rollout {rollout_rate:.0f} env steps/s, whole loop {rollout * args.updates / total:.0f} env steps/s"
    )
    venv.close()


if __name__ == "__main__":
    main()
