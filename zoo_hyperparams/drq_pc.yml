# DrQ on 3D point clouds (`--algo drq_pc`, class sb3_pointcloud.drq.DrQ), RL Zoo format.
# Values: Appendix A of "On the Efficacy of 3D Point Cloud Reinforcement Learning"
# (https://arxiv.org/abs/2306.06799). Usage (docs/zoo.md):
#   python -m rl_zoo3.train --algo drq_pc --env sb3_pointcloud/Reacher3D-v0 --conf-file zoo_hyperparams/drq_pc.yml
# - Extractors and augmentations are given by name (PointCloudPolicy resolves 'pointnet' / 'sparseconv' /
#   'cnn'; DrQ resolves augmentations: 'shift', 'rotate', 'shift+rotate', a list, or {name: kwargs}), so RL
#   Zoo's eval of the policy_kwargs string needs no imports.
# - Frame stacking is an env kwarg (frame_stack: clouds are stacked along the points axis); never use RL Zoo's
#   `frame_stack` hyperparameter (VecFrameStack concatenates along the channel axis).
# - The PlaNet action repeats are inside the DMC envs; n_timesteps counts agent steps: 500k env steps / repeat.
# - `sb3_pointcloud/<env>-pointcloud-v0` ids (mode baked in) share the entries of the plain ids.

# Generic point-cloud entry (any other env): the DMC settings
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
  encoder_tau: 0.05
  target_update_interval: 2
  actor_update_interval: 2
  ent_coef: auto_0.1
  augmentations: shift  # the paper shifts *or* rotates (rotate, shift+rotate also accepted)
  K: 2
  M: 2
  # PointNet [64, 128, 256] -> 50 (LayerNorm + ReLU); actor / critic MLPs as in DrQ
  policy_kwargs: "dict(features_extractor_class='pointnet', features_extractor_kwargs=dict(features_dim=50, mlp_dims=[64, 128, 256]), net_arch=[1024, 1024], log_std_bounds=(-10.0, 2.0))"

# Motivating example (Appendix A, Table "3D Reacher"): 128 points, PointNet [32, 64, 128] -> 128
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

# The velocity task (docs/envs.md, MovingReacher3D): 2 frames encoded by late fusion, with the CPU settings
# the temporal experiment measured (docs/results.md, "Temporal encoding": 1.50 m after 1e4 steps, 3 seeds);
# pick another temporal encoder with features_extractor_class='pointnet' (one-hot) or 'pointnet_motion'
sb3_pointcloud/MovingReacher3D-v0: &moving_reacher3d
  <<: *reacher3d
  env_kwargs:
    obs_mode: pointcloud
    frame_stack: 2
    image_size: 42
  n_timesteps: !!float 1e4
  batch_size: 32
  policy_kwargs: "dict(features_extractor_class='pointnet_late', features_extractor_kwargs=dict(features_dim=128, mlp_dims=[32, 64, 128]), net_arch=[256, 256], log_std_bounds=(-10.0, 2.0))"
sb3_pointcloud/MovingReacher3D-pointcloud-v0: *moving_reacher3d

dmc-task: &dmc_task  # (anchor only) the DMC tasks: 3 stacked frames, the encoder decoupled from the critic
  <<: *dmc
  env_kwargs:
    obs_mode: pointcloud
    frame_stack: 3
  # Departure from the paper (issue 44, docs/experiments/planet100k.md): the point encoder learns from a one-step
  # latent prediction and a 0.1-weighted reward model, and the critic's gradient stops at it
  # (encoder_critic_grad_scale=0); trained by the critic, it lost the state (PlaNet-100k ball_in_cup 0-266,
  # decoupled 940 / 842; reacher-easy 152 -> 866 / 817). The Reacher3D entries keep the paper's critic-trained
  # encoder (their findings were measured with it; the main job is level either way: 2.32 vs 2.33 m).
  policy_kwargs: "dict(features_extractor_class='pointnet', features_extractor_kwargs=dict(features_dim=50, mlp_dims=[64, 128, 256]), net_arch=[1024, 1024], log_std_bounds=(-10.0, 2.0), self_predictive_coef=1.0, reward_prediction_coef=0.1, encoder_critic_grad_scale=0.0)"

# The paper's released DMC settings (lz1oceani/pointcloud_rl: configs/mfrl/drq/dm_control/pn_shift.py and
# base/pn_base.py) where they differ from its text (Appendix A, the entries above): gamma 0.95 (text 0.99),
# the shift Unif(-0.04, 0.04) in x and height only (GlobalRotScaleTrans, translation_range=[0.04, 0, 0.04];
# text: Unif(0.15) on all axes) and PointNet without LayerNorm after its first layer (ignore_first_ln=True).
# Batch 256, warm-up 1000, K = M = 2, 3 frames and alpha's Adam betas (0.5, 0.999) are the same in both.
# Not an env id: select it with `hyperparams_key: dmc-paper-code` (experiment agents, e.g. planet-100k's
# "paper code" agent) or copy it under an env id for RL Zoo.
dmc-paper-code: &dmc_paper_code
  <<: *dmc_task
  gamma: 0.95
  augmentations:
    shift:
      c: [0.04, 0.0, 0.04]
  policy_kwargs: "dict(features_extractor_class='pointnet', features_extractor_kwargs=dict(features_dim=50, mlp_dims=[64, 128, 256], ignore_first_ln=True), net_arch=[1024, 1024], log_std_bounds=(-10.0, 2.0))"

# PlaNet benchmark (DMC, camera 0, 84x84 back-projected; agent points per task are the env default)
sb3_pointcloud/dmc-cartpole-swingup-v0: &cartpole
  <<: *dmc_task
  n_timesteps: !!float 62500  # action repeat 8
sb3_pointcloud/dmc-cartpole-swingup-pointcloud-v0: *cartpole
sb3_pointcloud/dmc-reacher-easy-v0: &reacher
  <<: *dmc_task
  n_timesteps: !!float 125000  # action repeat 4
sb3_pointcloud/dmc-reacher-easy-pointcloud-v0: *reacher
sb3_pointcloud/dmc-cheetah-run-v0: &cheetah
  <<: *dmc_task
  n_timesteps: !!float 125000  # action repeat 4
sb3_pointcloud/dmc-cheetah-run-pointcloud-v0: *cheetah
sb3_pointcloud/dmc-finger-spin-v0: &finger
  <<: *dmc_task
  n_timesteps: !!float 250000  # action repeat 2
sb3_pointcloud/dmc-finger-spin-pointcloud-v0: *finger
sb3_pointcloud/dmc-ball_in_cup-catch-v0: &ball_in_cup
  <<: *dmc_task
  n_timesteps: !!float 125000  # action repeat 4
sb3_pointcloud/dmc-ball_in_cup-catch-pointcloud-v0: *ball_in_cup
sb3_pointcloud/dmc-walker-walk-v0: &walker
  <<: *dmc_task
  n_timesteps: !!float 250000  # action repeat 2
sb3_pointcloud/dmc-walker-walk-pointcloud-v0: *walker
