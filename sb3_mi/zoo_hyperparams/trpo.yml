# TRPO (sb3_contrib) comparison settings for the envs of the Model Imitation paper, in rl-zoo3 format.
#
# rl-zoo3 2.9.2 ships tuned TRPO entries only for the v4 MuJoCo ids (and Pendulum-v1): the entries below are
# those tuned settings, unchanged, under the current v5 ids, so `--algo trpo` vs `--algo mi` compares against
# tuned settings rather than defaults. Where rl-zoo3 has no tuned entry the comment says what was used instead.
# `n_timesteps` is rl-zoo3's budget; for a fixed-budget comparison with MI pass `-n` (e.g. `-n 100000`).
# Master copy: sb3_mi/zoo_hyperparams/ (the top-level zoo_hyperparams/ is a symlink to it).

# Default hyperparameters for environments not explicitly listed (as in rl-zoo3)
default:
  n_timesteps: !!float 1e6
  policy: 'MlpPolicy'

# Tuned (rl-zoo3 Pendulum-v1, unchanged)
Pendulum-v1:
  n_envs: 2
  n_timesteps: !!float 1e5
  policy: 'MlpPolicy'
  n_steps: 1024
  gamma: 0.9
  n_critic_updates: 15
  use_sde: True
  sde_sample_freq: 4

# === Mujoco Envs ===
# Tuned (rl-zoo3 Hopper-v4 = its `mujoco-defaults`, i.e. its pybullet defaults with a 1e6 budget)
Hopper-v5: &mujoco-defaults
  normalize: true
  n_envs: 2
  n_timesteps: !!float 1e6
  policy: 'MlpPolicy'
  batch_size: 128
  n_steps: 1024
  gamma: 0.99
  gae_lambda: 0.95
  sub_sampling_factor: 1
  cg_max_steps: 25
  cg_damping: 0.1
  n_critic_updates: 20
  learning_rate: !!float 1e-3

# Tuned (rl-zoo3 Ant-v4). Ant-v5 adds the 78 contact forces to the observation by default; Ant-v4, where this
# entry was tuned, did not: they are switched off to keep the tuned 27-dim observation (same in mi.yml, ppo.yml)
Ant-v5:
  <<: *mujoco-defaults
  env_kwargs:
    include_cfrc_ext_in_observation: false

# Tuned (rl-zoo3 HalfCheetah-v4)
HalfCheetah-v5:
  <<: *mujoco-defaults
  target_kl: 0.04

# Tuned (rl-zoo3 Walker2d-v4 = its `mujoco-defaults`). Not a column of the paper: for issue 12's locomotion table
Walker2d-v5:
  <<: *mujoco-defaults

# Tuned (rl-zoo3 Swimmer-v4)
Swimmer-v5:
  <<: *mujoco-defaults
  gamma: 0.9999

# rl-zoo3 has no TRPO entry for MuJoCo Reacher: this is its tuned ReacherBulletEnv-v0 entry (same task, pybullet)
Reacher-v5:
  <<: *mujoco-defaults
  n_timesteps: !!float 3e5
  policy_kwargs: "dict(log_std_init=-1,
                       ortho_init=False,
                       activation_fn=nn.ReLU,
                       net_arch=dict(pi=[256, 256], vf=[256, 256])
                       )"

# Not tuned: rl-zoo3 has no TRPO entry for (Double) InvertedPendulum on any engine; its MuJoCo defaults are used
InvertedPendulum-v5:
  <<: *mujoco-defaults

# Not tuned (see InvertedPendulum-v5). Stands for the paper's "Cartpole" row, as in mi.yml
InvertedDoublePendulum-v5:
  <<: *mujoco-defaults
