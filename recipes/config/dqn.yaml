# CDQN / CD3QN (double + dueling) over the same GCN: `algorithm=cdqn` (default) or `algorithm=cd3qn`.
defaults:
  - dqn_schema        # the schema (src/drs_torchrl/training/config.py): typos, types, missing values refused
  - base
  - _self_
algorithm: cdqn           # cdqn | cd3qn
double_dqn: null          # null = true for cd3qn, false for cdqn
loss:
  gamma: 0.9
  loss_function: l2
  target_update: soft     # soft (Polyak, tau) | hard (every hard_update_interval optimiser steps)
  tau: 0.01
  hard_update_interval: 500
buffer:
  size: 50000
  batch_size: 64
  risk_prioritized: false # true: RiskPrioritizedSampler (priorities from risk at insertion, IS weights)
  kappa: 1.0
  beta: 0.4
exploration:
  eps_init: 1.0
  eps_end: 0.05
  annealing_frames: 12000
optim:
  lr: 5.0e-4
  fused: true           # torch's fused Adam kernel (one call for all parameters); false = the per-tensor loop
  updates_per_batch: 150  # gradient steps per collected batch
  max_grad_norm: 10.0
  max_bad_steps: 3       # non-finite optimiser steps in a row (skipped, logged) before the run stops with an error
