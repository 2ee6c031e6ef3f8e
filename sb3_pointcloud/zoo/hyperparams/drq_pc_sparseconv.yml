# DrQ with the SparseConvNet encoder (`--algo drq_pc`, class sb3_pointcloud.drq.DrQ), RL Zoo format: the
# network of the paper's released code ("paper_code": a point MLP [C, 32, 32], voxel mean pooling, three
# strided sparse convolutions of kernel 4 and stride 2, widths [64, 64, 128], global max-pool, 128
# features; pointcloud_rl configs/mfrl/drq/maniskill/base/sparse_conv_base.py). The paper text's network
# (submanifold convolutions [64, 128, 128]) is arch='paper_text' (docs/sparse_conv.md).
# "On the Efficacy of 3D Point Cloud Reinforcement Learning" (https://arxiv.org/abs/2306.06799).
# Usage (docs/zoo.md):
#   python -m rl_zoo3.train --algo drq_pc --env sb3_pointcloud/Reacher3D-v0 \
#     --conf-file zoo_hyperparams/drq_pc_sparseconv.yml
# - Reacher3D: the other values of drq_pc.yml's entry (Appendix A, "3D Reacher"); 0.75 m voxels, so that the
#   128 points, ~0.5 m apart on spheres of 1-2.5 m, have neighbours (the augmentation experiment's setting).
# - ManiSkill3 (needs `SB3PC_MANISKILL=1 bash scripts/setup.sh`): maniskill_drq_pc.yml's values (Appendix A,
#   ManiSkill) with the released code's 0.05 m voxels, inside the Dict(points, state) extractor.

sb3_pointcloud/Reacher3D-v0: &reacher3d
  env_kwargs:
    obs_mode: pointcloud
    num_points: 128
  n_timesteps: !!float 2e4
  policy: PointCloudPolicy
  learning_rate: !!float 1e-3
  buffer_size: 10000
  learning_starts: 300
  batch_size: 128
  gamma: 0.99
  tau: 0.01
  encoder_tau: 0.05
  target_update_interval: 2
  actor_update_interval: 2
  ent_coef: auto_0.1
  augmentations: shift
  K: 2
  M: 2
  policy_kwargs: "dict(features_extractor_class='sparseconv', features_extractor_kwargs=dict(arch='paper_code', features_dim=128, voxel_size=0.75), net_arch=[1024, 1024], log_std_bounds=(-10.0, 2.0))"
sb3_pointcloud/Reacher3D-pointcloud-v0: *reacher3d

maniskill: &maniskill
  n_timesteps: !!float 5e5
  policy: PointCloudPolicy
  learning_rate: !!float 1e-3
  buffer_size: 100000
  learning_starts: 1000
  batch_size: 256
  gamma: 0.95
  tau: 0.01
  encoder_tau: 0.05
  train_freq: 1
  gradient_steps: 1
  target_update_interval: 8
  actor_update_interval: 8
  ent_coef: auto_0.1
  augmentations: shift
  K: 2
  M: 2
  policy_kwargs: "dict(features_extractor_kwargs=dict(visual_extractor_class='sparseconv', features_dim=128, visual_extractor_kwargs=dict(arch='paper_code', voxel_size=0.05)), net_arch=[1024, 1024], log_std_bounds=(-10.0, 2.0))"

sb3_pointcloud/ManiSkill-PickCube-pointcloud-v0: *maniskill
sb3_pointcloud/ManiSkill-PushCube-pointcloud-v0: *maniskill
sb3_pointcloud/ManiSkill-PullCube-pointcloud-v0: *maniskill
sb3_pointcloud/ManiSkill-PokeCube-pointcloud-v0: *maniskill
sb3_pointcloud/ManiSkill-StackCube-pointcloud-v0: *maniskill
sb3_pointcloud/ManiSkill-PlaceSphere-pointcloud-v0: *maniskill
sb3_pointcloud/ManiSkill-LiftPegUpright-pointcloud-v0: *maniskill
sb3_pointcloud/ManiSkill-OpenCabinetDrawer-pointcloud-v0: *maniskill
sb3_pointcloud/ManiSkill-OpenCabinetDoor-pointcloud-v0: *maniskill
