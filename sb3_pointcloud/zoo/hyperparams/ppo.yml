# Stock SB3 PPO with `PointCloudPolicy` (`--algo ppo`): an on-policy baseline beside the paper's SAC / DrQ.
# The paper trains no PPO; these are SB3 / RL Zoo's usual PPO settings with the paper's encoders
# (Appendix A of https://arxiv.org/abs/2306.06799). Usage (docs/zoo.md):
#   python -m rl_zoo3.train --algo ppo --env sb3_pointcloud/Reacher3D-v0 --conf-file zoo_hyperparams/ppo.yml
# `PointCloudPolicy` is SB3's ActorCriticPolicy with the package's default extractor for the space (PointNet
# for clouds, the DrQ CNN for images, PointNet + state for Dict(points, state)); one extractor serves the
# policy and the value function (SB3's default for PPO).

# Motivating example: one-step episodes (a bandit), so gamma does not matter; 128 points, PointNet [32, 64,
# 128] -> 128 as for DrQ.
sb3_pointcloud/Reacher3D-v0: &reacher3d
  env_kwargs:
    obs_mode: pointcloud
  n_envs: 4
  n_timesteps: !!float 1e5
  policy: PointCloudPolicy
  n_steps: 256
  batch_size: 64
  n_epochs: 10
  learning_rate: !!float 3e-4
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  normalize_advantage: true
  policy_kwargs: "dict(features_extractor_class='pointnet', features_extractor_kwargs=dict(features_dim=128, mlp_dims=[32, 64, 128]), net_arch=dict(pi=[256, 256], vf=[256, 256]), log_std_init=-0.5)"
sb3_pointcloud/Reacher3D-pointcloud-v0: *reacher3d

# PlaNet DMC (PointNet [64, 128, 256] -> 50 as for DrQ). n_timesteps: 500k env steps / action repeat 8.
sb3_pointcloud/dmc-cartpole-swingup-v0: &cartpole
  env_kwargs:
    obs_mode: pointcloud
    frame_stack: 3  # the paper's (and DrQ's) stack for DMC, also the env default
  n_envs: 4
  n_timesteps: !!float 62500
  policy: PointCloudPolicy
  n_steps: 512
  batch_size: 128
  n_epochs: 10
  learning_rate: !!float 3e-4
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  policy_kwargs: "dict(features_extractor_class='pointnet', features_extractor_kwargs=dict(features_dim=50, mlp_dims=[64, 128, 256]), net_arch=dict(pi=[256, 256], vf=[256, 256]), log_std_init=-0.5)"
sb3_pointcloud/dmc-cartpole-swingup-pointcloud-v0: *cartpole
