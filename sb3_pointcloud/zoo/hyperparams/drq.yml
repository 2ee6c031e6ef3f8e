# Image baselines of the paper: DrQ with its CNN on RGB and RGB-D (`--algo drq`, class sb3_pointcloud.drq.DrQ).
# Values: Appendix A of https://arxiv.org/abs/2306.06799 (same SAC settings as the point-cloud agents; DrQ's
# random shift, pad 4). Usage (docs/zoo.md):
#   python -m rl_zoo3.train --algo drq --env sb3_pointcloud/dmc-cheetah-run-rgb-v0 --conf-file zoo_hyperparams/drq.yml
# Keys are the ids with the observation mode baked in (so RGB and RGB-D runs get separate log folders); their
# env_kwargs repeat obs_mode for clarity. Images are 84x84 uint8, channels last; RL Zoo adds VecTransposeImage.
# Frame stacking is an env kwarg (frame_stack: channels axis, DrQ layout), not RL Zoo's `frame_stack`.

default: &dmc_rgb
  env_kwargs:
    obs_mode: rgb
  n_timesteps: !!float 5e5
  policy: PointCloudPolicy  # picks the DrQ CNN for image spaces; explicit below
  learning_rate: !!float 1e-3
  buffer_size: 100000
  learning_starts: 1000
  batch_size: 256
  gamma: 0.99
  tau: 0.01
  encoder_tau: 0.05
  target_update_interval: 2
  actor_update_interval: 2
  ent_coef: auto_0.1
  augmentations:
    shift2d:
      pad: 4
  K: 2
  M: 2
  # DrQ encoder -> 50 features (equal to the PointNet agents')
  policy_kwargs: "dict(features_extractor_class='cnn', features_extractor_kwargs=dict(features_dim=50), net_arch=[1024, 1024], log_std_bounds=(-10.0, 2.0))"
default-rgbd: &dmc_rgbd  # (anchor only; RL Zoo reads env ids and `default`)
  <<: *dmc_rgb
  env_kwargs:
    obs_mode: rgbd

# Motivating example: CNN -> 128 features; buffer 10k, warm-up 300, batch 128
sb3_pointcloud/Reacher3D-rgb-v0: &reacher3d_rgb
  <<: *dmc_rgb
  n_timesteps: !!float 2e4
  buffer_size: 10000
  learning_starts: 300
  batch_size: 128
  policy_kwargs: "dict(features_extractor_class='cnn', features_extractor_kwargs=dict(features_dim=128), net_arch=[1024, 1024], log_std_bounds=(-10.0, 2.0))"
sb3_pointcloud/Reacher3D-rgbd-v0:
  <<: *reacher3d_rgb
  env_kwargs:
    obs_mode: rgbd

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
sb3_pointcloud/dmc-cartpole-swingup-rgb-v0: {<<: *dmc_task_rgb, n_timesteps: !!float 62500}
sb3_pointcloud/dmc-cartpole-swingup-rgbd-v0: {<<: *dmc_task_rgbd, n_timesteps: !!float 62500}
sb3_pointcloud/dmc-reacher-easy-rgb-v0: {<<: *dmc_task_rgb, n_timesteps: !!float 125000}
sb3_pointcloud/dmc-reacher-easy-rgbd-v0: {<<: *dmc_task_rgbd, n_timesteps: !!float 125000}
sb3_pointcloud/dmc-cheetah-run-rgb-v0: {<<: *dmc_task_rgb, n_timesteps: !!float 125000}
sb3_pointcloud/dmc-cheetah-run-rgbd-v0: {<<: *dmc_task_rgbd, n_timesteps: !!float 125000}
sb3_pointcloud/dmc-finger-spin-rgb-v0: {<<: *dmc_task_rgb, n_timesteps: !!float 250000}
sb3_pointcloud/dmc-finger-spin-rgbd-v0: {<<: *dmc_task_rgbd, n_timesteps: !!float 250000}
sb3_pointcloud/dmc-ball_in_cup-catch-rgb-v0: {<<: *dmc_task_rgb, n_timesteps: !!float 125000}
sb3_pointcloud/dmc-ball_in_cup-catch-rgbd-v0: {<<: *dmc_task_rgbd, n_timesteps: !!float 125000}
sb3_pointcloud/dmc-walker-walk-rgb-v0: {<<: *dmc_task_rgb, n_timesteps: !!float 250000}
sb3_pointcloud/dmc-walker-walk-rgbd-v0: {<<: *dmc_task_rgbd, n_timesteps: !!float 250000}
