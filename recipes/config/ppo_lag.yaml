# PPO-Lagrangian: the constrained-RL baseline (cost = collision + low-TTC steps), same GCN networks as CPPO.
defaults:
  - ppo_lag_schema        # the schema (src/drs_torchrl/training/config.py): typos, types, missing values refused
  - base
  - _self_
algorithm: ppo_lag
loss:
  gamma: 0.9             # discount per env (decision) step; ignored when gamma_per_second is set
  gamma_per_second: 0.9  # discount per second of simulated time (gamma = gamma_per_second ** dt); null = gamma
  reward_scale: 0.01     # the task reward x this before the GAE (logged returns stay raw)
  lmbda: 0.95
  clip_epsilon: 0.2
  entropy_coeff: 0.003
  critic_coeff: 0.5
  cost_critic_coeff: 0.5
  loss_critic_type: smooth_l1
  normalize_advantage: true
  cost_limit: 0.02        # allowed mean cost per alive AV-step
  lagrange_init: 0.0
  lagrange_lr: 0.05
  lagrange_max: 100.0
  ttc_threshold: 1.5      # s; null = collision-only cost
  ttc_cost_weight: 0.5
optim:
  lr: 1.5e-3
  fused: true           # torch's fused Adam kernel (one call for all parameters); false = the per-tensor loop
  epochs: 10
  minibatch_size: 256   # with lr_schedule linear, as DRS-PPO and CPPO (issue 31; not measured for PPO-Lagrangian yet)
  max_grad_norm: 1.0
  max_bad_steps: 3       # non-finite optimiser steps in a row (skipped, logged) before the run stops with an error
  target_kl: null        # KL early stop (SB3's target_kl): the epochs end at the first minibatch whose approximate KL > 1.5 x this
  lr_schedule: linear    # constant | linear (optim.lr decayed to 0 over the run; docs/results/issue31)
