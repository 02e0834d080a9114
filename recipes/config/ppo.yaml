# CPPO: centralised PPO on the same GCN task network, stock TorchRL ClipPPOLoss.
defaults:
  - base
  - _self_
algorithm: cppo
loss:
  gamma: 0.9             # discount per env (decision) step; ignored when gamma_per_second is set
  gamma_per_second: null # discount per second of simulated time (gamma = gamma_per_second ** dt)
  reward_scale: 1.0      # both rewards x this before the GAEs (logged returns stay raw)
  lmbda: 0.95
  clip_epsilon: 0.2
  entropy_coeff: 0.01
  critic_coeff: 0.5
  loss_critic_type: smooth_l1
  normalize_advantage: true
optim:
  lr: 7.5e-4
  epochs: 3
  minibatch_size: 64
  max_grad_norm: 1.0
  max_bad_steps: 3       # non-finite optimiser steps in a row (skipped, logged) before the run stops with an error
