# DrQ with the point-patch transformers (`--algo drq_pc`, class sb3_pointcloud.drq.DrQ), RL Zoo format:
# PointPatchRL's tokens (https://arxiv.org/abs/2410.18800; farthest-point centres, kNN patches, a
# mini-PointNet per patch, a pre-LN transformer), and their spatio-temporal form, which attends over the
# patches of all stacked frames (docs/algorithms.md, "Temporal encoders"). The other values are those of
# drq_pc.yml (Appendix A of https://arxiv.org/abs/2306.06799, and the temporal experiment's CPU sizes).
# Usage (docs/zoo.md):
#   python -m rl_zoo3.train --algo drq_pc --env sb3_pointcloud/MovingReacher3D-v0 \
#     --conf-file zoo_hyperparams/drq_pc_pointpatch.yml

# The velocity task: 2 frames, 16 patches of 16 points per frame, attention across the frames
# (1.42 +- 0.16 m after 1e4 steps, 3 seeds). For more precision in the same env steps, at ~3x the wall time:
# batch_size: 16 with gradient_steps: 4 gave 0.90 +- 0.08 m (docs/results.md, "The batch size"); 8 updates no more.
sb3_pointcloud/MovingReacher3D-v0: &moving_reacher3d
  env_kwargs:
    obs_mode: pointcloud
    num_points: 128
    frame_stack: 2
    image_size: 42
  n_timesteps: !!float 1e4
  policy: PointCloudPolicy
  learning_rate: !!float 1e-3
  buffer_size: 10000
  learning_starts: 300
  batch_size: 32
  gamma: 0.99
  tau: 0.01
  encoder_tau: 0.05
  target_update_interval: 2
  actor_update_interval: 2
  ent_coef: auto_0.1
  augmentations: shift
  K: 2
  M: 2
  policy_kwargs: "dict(features_extractor_class='pointpatch_st', features_extractor_kwargs=dict(features_dim=128, num_patches=16, patch_size=16, mlp_dims=[32], width=64, layers=2), net_arch=[256, 256], log_std_bounds=(-10.0, 2.0))"
sb3_pointcloud/MovingReacher3D-pointcloud-v0: *moving_reacher3d

# One frame: the single-cloud point-patch transformer on the 3D Reacher
sb3_pointcloud/Reacher3D-v0: &reacher3d
  <<: *moving_reacher3d
  env_kwargs:
    obs_mode: pointcloud
    num_points: 128
  n_timesteps: !!float 2e4
  batch_size: 128
  policy_kwargs: "dict(features_extractor_class='pointpatch', features_extractor_kwargs=dict(features_dim=128, num_patches=16, patch_size=16, mlp_dims=[32], width=64, layers=2), net_arch=[1024, 1024], log_std_bounds=(-10.0, 2.0))"
sb3_pointcloud/Reacher3D-pointcloud-v0: *reacher3d
