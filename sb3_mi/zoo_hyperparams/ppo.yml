# PPO comparison settings for the envs of the Model Imitation paper, in rl-zoo3 format.
#
# rl-zoo3 2.9.2 ships tuned PPO entries only for older MuJoCo ids (v4, and v2 for Reacher/InvertedPendulum/
# InvertedDoublePendulum) plus Pendulum-v1: the entries below are those settings, unchanged, under the current
# v5 ids, so `--algo ppo` vs `--algo mi` compares against tuned settings rather than defaults.
# `n_timesteps` is rl-zoo3's budget; for a fixed-budget comparison with MI pass `-n` (e.g. `-n 100000`).
# Master copy: sb3_mi/zoo_hyperparams/ (the top-level zoo_hyperparams/ is a symlink to it).

# Default hyperparameters for environments not explicitly listed (as in rl-zoo3)
default:
  n_timesteps: !!float 1e6
  policy: 'MlpPolicy'

# Tuned (rl-zoo3 Pendulum-v1, unchanged)
Pendulum-v1:
  n_envs: 4
  n_timesteps: !!float 1e5
  policy: 'MlpPolicy'
  n_steps: 1024
  gae_lambda: 0.95
  gamma: 0.9
  n_epochs: 10
  ent_coef: 0.0
  learning_rate: !!float 1e-3
  clip_range: 0.2
  use_sde: True
  sde_sample_freq: 4

# === Mujoco Envs ===
# rl-zoo3 Ant-v4 (its `mujoco-defaults`: VecNormalize + PPO defaults; its tuned Ant-v4 entry is commented out there).
# Ant-v5 adds the 78 contact forces to the observation by default; Ant-v4 did not: they are switched off to keep
# the 27-dim observation of the v4 entry (same in mi.yml and trpo.yml)
Ant-v5:
  normalize: true
  n_timesteps: !!float 1e6
  policy: 'MlpPolicy'
  env_kwargs:
    include_cfrc_ext_in_observation: false

# Tuned (rl-zoo3 Swimmer-v4)
Swimmer-v5:
  normalize: true
  n_timesteps: !!float 1e6
  policy: 'MlpPolicy'
  gamma: 0.9999
  n_envs: 4
  n_steps: 1024
  batch_size: 256
  learning_rate: !!float 6e-4
  gae_lambda: 0.98

# Tuned (rl-zoo3 HalfCheetah-v4)
HalfCheetah-v5:
  normalize: true
  n_envs: 1
  policy: 'MlpPolicy'
  n_timesteps: !!float 1e6
  batch_size: 64
  n_steps: 512
  gamma: 0.98
  learning_rate: 2.0633e-05
  ent_coef: 0.000401762
  clip_range: 0.1
  n_epochs: 20
  gae_lambda: 0.92
  max_grad_norm: 0.8
  vf_coef: 0.58096
  policy_kwargs: "dict(
                    log_std_init=-2,
                    ortho_init=False,
                    activation_fn=nn.ReLU,
                    net_arch=dict(pi=[256, 256], vf=[256, 256])
                  )"

# Tuned (rl-zoo3 Hopper-v4)
Hopper-v5:
  normalize: true
  n_envs: 1
  policy: 'MlpPolicy'
  n_timesteps: !!float 1e6
  batch_size: 32
  n_steps: 512
  gamma: 0.999
  learning_rate: 9.80828e-05
  ent_coef: 0.00229519
  clip_range: 0.2
  n_epochs: 5
  gae_lambda: 0.99
  max_grad_norm: 0.7
  vf_coef: 0.835671
  policy_kwargs: "dict(
                    log_std_init=-2,
                    ortho_init=False,
                    activation_fn=nn.ReLU,
                    net_arch=dict(pi=[256, 256], vf=[256, 256])
                  )"

# Tuned (rl-zoo3 Walker2d-v4, unchanged). Not a column of the paper: for issue 12's locomotion table
Walker2d-v5:
  normalize: true
  n_envs: 1
  policy: 'MlpPolicy'
  n_timesteps: !!float 1e6
  batch_size: 32
  n_steps: 512
  gamma: 0.99
  learning_rate: 5.05041e-05
  ent_coef: 0.000585045
  clip_range: 0.1
  n_epochs: 20
  gae_lambda: 0.95
  max_grad_norm: 1
  vf_coef: 0.871923

# Tuned (rl-zoo3 InvertedDoublePendulum-v2). Stands for the paper's "Cartpole" row, as in mi.yml
InvertedDoublePendulum-v5:
  normalize: true
  n_envs: 1
  policy: 'MlpPolicy'
  n_timesteps: !!float 1e6
  batch_size: 512
  n_steps: 128
  gamma: 0.98
  learning_rate: 0.000155454
  ent_coef: 1.05057e-06
  clip_range: 0.4
  n_epochs: 10
  gae_lambda: 0.8
  max_grad_norm: 0.5
  vf_coef: 0.695929

# Tuned (rl-zoo3 InvertedPendulum-v2)
InvertedPendulum-v5:
  normalize: true
  n_envs: 1
  policy: 'MlpPolicy'
  n_timesteps: !!float 1e6
  batch_size: 64
  n_steps: 32
  gamma: 0.999
  learning_rate: 0.000222425
  ent_coef: 1.37976e-07
  clip_range: 0.4
  n_epochs: 5
  gae_lambda: 0.9
  max_grad_norm: 0.3
  vf_coef: 0.19816

# Tuned (rl-zoo3 Reacher-v2)
Reacher-v5:
  normalize: true
  n_envs: 1
  policy: 'MlpPolicy'
  n_timesteps: !!float 1e6
  batch_size: 32
  n_steps: 512
  gamma: 0.9
  learning_rate: 0.000104019
  ent_coef: 7.52585e-08
  clip_range: 0.3
  n_epochs: 5
  gae_lambda: 1.0
  max_grad_norm: 0.9
  vf_coef: 0.950368
