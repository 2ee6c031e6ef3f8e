# Stock SB3 PPO with `PointCloudPolicy` on ManiSkill3's batched GPU simulation (`--algo ppo`), RL Zoo format.
# Modelled on ManiSkill3's own PPO baseline (examples/baselines/ppo, CleanRL-style: `--num_envs=512
# --gamma=0.8 --gae_lambda=0.9 --update_epochs=8 --target_kl=0.1 --num_minibatches=32 --num_steps=50`,
# lr 3e-4, clip 0.2, vf coef 0.5, max grad norm 0.5), in SB3 terms: n_envs 512, n_steps 50 per env,
# batch_size = 512 * 50 / 32 = 800, n_epochs 8. The encoder is the paper's ManiSkill PointNet
# (Appendix A of https://arxiv.org/abs/2306.06799): [128, 128, 256] -> 128, with the proprioceptive state.
# `env_kwargs.sim_backend` makes sb3_pointcloud's RL Zoo registration build one batched
# ManiSkillPointCloudVecEnv of n_envs scenes (docs/zoo.md, docs/maniskill.md) instead of n_envs processes.
# Usage, on a CUDA machine (needs `SB3PC_MANISKILL=1 bash scripts/setup.sh`):
#   python -m rl_zoo3.train --algo ppo --env sb3_pointcloud/ManiSkill-PickCube-pointcloud-v0 \
#     --conf-file zoo_hyperparams/maniskill_ppo.yml
# Without a GPU (ManiSkill's CPU simulation takes one scene per process), the same code path runs with
#   --env-kwargs sim_backend:"'physx_cpu'" -params n_envs:1 n_steps:64 batch_size:64

maniskill: &maniskill
  env_kwargs:
    sim_backend: physx_cuda
  n_envs: 512
  n_timesteps: !!float 5e7
  policy: PointCloudPolicy
  n_steps: 50
  batch_size: 800
  n_epochs: 8
  learning_rate: !!float 3e-4
  gamma: 0.8
  gae_lambda: 0.9
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  target_kl: 0.1
  policy_kwargs: "dict(features_extractor_kwargs=dict(visual_extractor_class='pointnet', features_dim=128, visual_extractor_kwargs=dict(mlp_dims=[128, 128, 256])), net_arch=dict(pi=[256, 256, 256], vf=[256, 256, 256]), log_std_init=-0.5)"

sb3_pointcloud/ManiSkill-PickCube-pointcloud-v0: *maniskill
sb3_pointcloud/ManiSkill-PushCube-pointcloud-v0: *maniskill
