# DrQ on ManiSkill3 point clouds (`--algo drq_pc`, class sb3_pointcloud.drq.DrQ), RL Zoo format.
# Values: Appendix A, Table "Hyperparameters for SAC on ManiSkill tasks" of "On the Efficacy of 3D Point
# Cloud Reinforcement Learning" (https://arxiv.org/abs/2306.06799): Adam lr 1e-3 (also alpha), gamma 0.95,
# initial temperature 0.1, actor / target update interval 8, tau 0.01 (0.05 for the visual backbone),
# buffer 100k, 1000 warm-up steps, batch 256, log-std bounds [-10, 2]; PointNet [128, 128, 256] -> 128
# features, concatenated with the proprioceptive "state" (PointCloudDictExtractor, the default for the
# Dict(points, state) observation of these envs). Observations: 800 target + 400 robot points, ground
# (and table) removed, xyz + rgb + robot/target/other one-hot (docs/maniskill.md).
# Usage (needs `SB3PC_MANISKILL=1 bash scripts/setup.sh`):
#   python -m rl_zoo3.train --algo drq_pc --env sb3_pointcloud/ManiSkill-PickCube-pointcloud-v0 \
#     --conf-file zoo_hyperparams/maniskill_drq_pc.yml
# - train_freq 1 / gradient_steps 1: one CPU env (ManiSkill's CPU simulation runs one env per process).
#   With ManiSkillPointCloudVecEnv (GPU simulation, n envs) keep about one gradient step per env step:
#   train_freq 1 and gradient_steps = n / (steps between updates you can afford).
# - net_arch [1024, 1024]: the paper keeps the DMC actor / critic MLPs on ManiSkill.
# - env_kwargs go to make_maniskill_pointcloud_env (points_per_group, drop_table, frame, reward_mode ...).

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
  augmentations: shift  # the paper shifts *or* rotates (rotate, shift+rotate also accepted)
  K: 2
  M: 2
  policy_kwargs: "dict(features_extractor_kwargs=dict(visual_extractor_class='pointnet', features_dim=128, visual_extractor_kwargs=dict(mlp_dims=[128, 128, 256])), net_arch=[1024, 1024], log_std_bounds=(-10.0, 2.0))"

# ManiSkill3 tabletop tasks (Panda), no asset download needed
sb3_pointcloud/ManiSkill-PickCube-pointcloud-v0: *maniskill
sb3_pointcloud/ManiSkill-PushCube-pointcloud-v0: *maniskill
sb3_pointcloud/ManiSkill-PullCube-pointcloud-v0: *maniskill
sb3_pointcloud/ManiSkill-PokeCube-pointcloud-v0: *maniskill
sb3_pointcloud/ManiSkill-StackCube-pointcloud-v0: *maniskill
sb3_pointcloud/ManiSkill-PlaceSphere-pointcloud-v0: *maniskill
sb3_pointcloud/ManiSkill-LiftPegUpright-pointcloud-v0: *maniskill
# The paper's tasks on ManiSkill3 (Fetch; need PartNet-Mobility: python -m mani_skill.utils.download_asset
# partnet_mobility_cabinet -y, with MS_ASSET_DIR set where they should go)
sb3_pointcloud/ManiSkill-OpenCabinetDrawer-pointcloud-v0: *maniskill
sb3_pointcloud/ManiSkill-OpenCabinetDoor-pointcloud-v0: *maniskill
