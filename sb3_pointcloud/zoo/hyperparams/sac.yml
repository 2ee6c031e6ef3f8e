# Stock SB3 SAC with `PointCloudPolicy` (`--algo sac`), on point clouds and on the image baselines.
# Values: Appendix A of https://arxiv.org/abs/2306.06799 where stock SAC has the knob. Usage (docs/zoo.md):
#   python -m rl_zoo3.train --algo sac --env sb3_pointcloud/Reacher3D-v0 --conf-file zoo_hyperparams/sac.yml
# Stock SAC has no encoder tau (0.05) and no actor update interval (2), and trains a shared extractor with the
# actor loss (SB3); here actor and critic have their own extractor (share_features_extractor=False, SB3's
# default). Nor does it have the paper's target update interval 2: SB3's SAC tests `gradient_step %
# target_update_interval` with the index of the gradient step *within one train() call*, which is always 0
# with gradient_steps=1, so the entry would be a no-op; it is left at SB3's 1 (targets updated every step). For the paper's SAC exactly, use `--algo drq_pc` (or `drq`) with `augmentations: null`
# (-params augmentations:None): DrQ without augmentation is SAC with DrQ's encoder routing and intervals.
# Point-cloud entries use the plain ids (obs_mode in env_kwargs), image entries the ids with the mode baked in.

default: &dmc
  env_kwargs:
    obs_mode: pointcloud
  n_timesteps: !!float 5e5
  policy: PointCloudPolicy
  learning_rate: !!float 1e-3
  buffer_size: 100000
  learning_starts: 1000
  batch_size: 256
  gamma: 0.99
  tau: 0.01
  ent_coef: auto_0.1
  policy_kwargs: "dict(features_extractor_class='pointnet', features_extractor_kwargs=dict(features_dim=50, mlp_dims=[64, 128, 256]), net_arch=[1024, 1024], log_std_bounds=(-10.0, 2.0))"
default-rgb: &dmc_rgb  # (anchor only)
  <<: *dmc
  env_kwargs:
    obs_mode: rgb
  policy_kwargs: "dict(features_extractor_class='cnn', features_extractor_kwargs=dict(features_dim=50), net_arch=[1024, 1024], log_std_bounds=(-10.0, 2.0))"
default-rgbd: &dmc_rgbd  # (anchor only)
  <<: *dmc_rgb
  env_kwargs:
    obs_mode: rgbd

# Motivating example: 128 points, PointNet [32, 64, 128] -> 128 (CNN -> 128); buffer 10k, warm-up 300, batch 128
sb3_pointcloud/Reacher3D-v0: &reacher3d
  <<: *dmc
  env_kwargs:
    obs_mode: pointcloud
    num_points: 128
  n_timesteps: !!float 2e4
  buffer_size: 10000
  learning_starts: 300
  batch_size: 128
  policy_kwargs: "dict(features_extractor_class='pointnet', features_extractor_kwargs=dict(features_dim=128, mlp_dims=[32, 64, 128]), net_arch=[1024, 1024], log_std_bounds=(-10.0, 2.0))"
sb3_pointcloud/Reacher3D-pointcloud-v0: *reacher3d
sb3_pointcloud/Reacher3D-rgb-v0: &reacher3d_rgb
  <<: *reacher3d
  env_kwargs:
    obs_mode: rgb
  policy_kwargs: "dict(features_extractor_class='cnn', features_extractor_kwargs=dict(features_dim=128), net_arch=[1024, 1024], log_std_bounds=(-10.0, 2.0))"
sb3_pointcloud/Reacher3D-rgbd-v0:
  <<: *reacher3d_rgb
  env_kwargs:
    obs_mode: rgbd

dmc-task: &dmc_task  # (anchor only) the DMC tasks: 3 stacked frames
  <<: *dmc
  env_kwargs:
    obs_mode: pointcloud
    frame_stack: 3
dmc-task-rgb: &dmc_task_rgb  # (anchor only) the DMC tasks: 3 stacked frames
  <<: *dmc_rgb
  env_kwargs:
    obs_mode: rgb
    frame_stack: 3
dmc-task-rgbd: &dmc_task_rgbd  # (anchor only) the DMC tasks: 3 stacked frames
  <<: *dmc_rgb
  env_kwargs:
    obs_mode: rgbd
    frame_stack: 3

# PlaNet benchmark (n_timesteps: 500k env steps / action repeat)
sb3_pointcloud/dmc-cartpole-swingup-v0: {<<: *dmc_task, n_timesteps: !!float 62500}
sb3_pointcloud/dmc-cartpole-swingup-rgb-v0: {<<: *dmc_task_rgb, n_timesteps: !!float 62500}
sb3_pointcloud/dmc-cartpole-swingup-rgbd-v0: {<<: *dmc_task_rgbd, n_timesteps: !!float 62500}
sb3_pointcloud/dmc-reacher-easy-v0: {<<: *dmc_task, n_timesteps: !!float 125000}
sb3_pointcloud/dmc-reacher-easy-rgb-v0: {<<: *dmc_task_rgb, n_timesteps: !!float 125000}
sb3_pointcloud/dmc-reacher-easy-rgbd-v0: {<<: *dmc_task_rgbd, n_timesteps: !!float 125000}
sb3_pointcloud/dmc-cheetah-run-v0: {<<: *dmc_task, n_timesteps: !!float 125000}
sb3_pointcloud/dmc-cheetah-run-rgb-v0: {<<: *dmc_task_rgb, n_timesteps: !!float 125000}
sb3_pointcloud/dmc-cheetah-run-rgbd-v0: {<<: *dmc_task_rgbd, n_timesteps: !!float 125000}
sb3_pointcloud/dmc-finger-spin-v0: {<<: *dmc_task, n_timesteps: !!float 250000}
sb3_pointcloud/dmc-finger-spin-rgb-v0: {<<: *dmc_task_rgb, n_timesteps: !!float 250000}
sb3_pointcloud/dmc-finger-spin-rgbd-v0: {<<: *dmc_task_rgbd, n_timesteps: !!float 250000}
sb3_pointcloud/dmc-ball_in_cup-catch-v0: {<<: *dmc_task, n_timesteps: !!float 125000}
sb3_pointcloud/dmc-ball_in_cup-catch-rgb-v0: {<<: *dmc_task_rgb, n_timesteps: !!float 125000}
sb3_pointcloud/dmc-ball_in_cup-catch-rgbd-v0: {<<: *dmc_task_rgbd, n_timesteps: !!float 125000}
sb3_pointcloud/dmc-walker-walk-v0: {<<: *dmc_task, n_timesteps: !!float 250000}
sb3_pointcloud/dmc-walker-walk-rgb-v0: {<<: *dmc_task_rgb, n_timesteps: !!float 250000}
sb3_pointcloud/dmc-walker-walk-rgbd-v0: {<<: *dmc_task_rgbd, n_timesteps: !!float 250000}
