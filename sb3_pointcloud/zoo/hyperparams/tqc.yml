# sb3-contrib's TQC with `PointCloudPolicy` (`--algo tqc`): SAC with truncated quantile critics.
# The paper trains no TQC; the values are its SAC settings (Appendix A of https://arxiv.org/abs/2306.06799)
# where TQC has the knob, plus TQC's own defaults (25 quantiles per critic, 2 dropped per net). Usage:
#   python -m rl_zoo3.train --algo tqc --env sb3_pointcloud/Reacher3D-v0 --conf-file zoo_hyperparams/tqc.yml
# Like stock SAC, TQC's target_update_interval counts within one train() call (a no-op with
# gradient_steps=1), so it is not set; the actor loss trains the actor's extractor (SB3's routing).

sb3_pointcloud/Reacher3D-v0: &reacher3d
  env_kwargs:
    obs_mode: pointcloud
  n_timesteps: !!float 2e4
  policy: PointCloudPolicy
  learning_rate: !!float 1e-3
  buffer_size: 10000
  learning_starts: 300
  batch_size: 128
  gamma: 0.99
  tau: 0.01
  ent_coef: auto_0.1
  top_quantiles_to_drop_per_net: 2
  policy_kwargs: "dict(features_extractor_class='pointnet', features_extractor_kwargs=dict(features_dim=128, mlp_dims=[32, 64, 128]), net_arch=[1024, 1024], n_quantiles=25)"
sb3_pointcloud/Reacher3D-pointcloud-v0: *reacher3d

# PlaNet DMC (PointNet [64, 128, 256] -> 50). n_timesteps: 500k env steps / action repeat 8.
sb3_pointcloud/dmc-cartpole-swingup-v0: &cartpole
  <<: *reacher3d
  env_kwargs:
    obs_mode: pointcloud
    frame_stack: 3  # the paper's (and DrQ's) stack for DMC, also the env default
  n_timesteps: !!float 62500
  buffer_size: 100000
  learning_starts: 1000
  batch_size: 256
  policy_kwargs: "dict(features_extractor_class='pointnet', features_extractor_kwargs=dict(features_dim=50, mlp_dims=[64, 128, 256]), net_arch=[1024, 1024], n_quantiles=25)"
sb3_pointcloud/dmc-cartpole-swingup-pointcloud-v0: *cartpole
