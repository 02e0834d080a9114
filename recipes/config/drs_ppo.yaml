# DRS-PPO: DCZ risk + alpha schedule, hybrid task/safety actor, DualPPOLoss on risk-prioritised minibatches,
# parameter-norm projection after each step. `python recipes/drs_ppo.py` = the README's main job.
defaults:
  - drs_ppo_schema        # the schema (src/drs_torchrl/training/config.py): typos, types, missing values refused
  - base
  - _self_
algorithm: drs_ppo
collector:              # the main job's collection: 2 processes x 11 LVEB worlds in one SUMO each, one training episode
  num_workers: 2        # (28 decisions) per world per batch: 2 x 11 x 28 = 616 frames (issue 27; docs/performance.md)
  num_worlds: 11
  frames_per_batch: 616
  total_frames: 48048   # 78 iterations
alpha:                  # AlphaScheduler keyword arguments
  alpha0: 0.8
  tau_risk: 0.5
  mode: piecewise       # piecewise (paper) | smooth
model:
  safety_ratio: 0.27
  shared_critic: true
  safety_reads_risk: false  # the safety head also reads the agent's DCZ risk (beyond the paper; docs/learner.md)
loss:
  ratio_mode: paper     # paper (Algorithm 1) | paper_is (its per-head ratios, each head IS-weighted to its own policy) | hybrid (the ratio of the policy that collected the data); docs/learner.md
  head_weights: alpha   # alpha (the paper: task surrogate x (1 - alpha), safety x alpha) | none (plain PPO on the hybrid)
  gamma: 0.9             # discount per env (decision) step; ignored when gamma_per_second is set
  gamma_per_second: 0.9  # discount per second of simulated time (gamma = gamma_per_second ** dt); null = gamma
  reward_scale: 0.01     # both rewards x this before the GAEs (logged returns stay raw)
  lmbda: 0.95
  clip_epsilon: 0.2
  entropy_coeff: 0.003
  critic_coeff: 0.5
  loss_critic_type: smooth_l1
  normalize_advantage: true
sampler:                # RiskRolloutMinibatcher (on-policy, risk-prioritised minibatches with IS weights)
  kappa: 1.0
  beta: 1.0
  floor: 0.001
  without_replacement: false
projection:             # ParameterNormProjection (docs/learner.md: the bounds and how often they act)
  enabled: true
  max_norm: null        # a fixed C (paper preset: 12); null: C = headroom |theta_0|, rho C = safety_headroom |phi_0|
  headroom: 2.4         # the task ball over the task actor's initial norm (>= 1: inactive at initialisation)
  safety_headroom: 2.65 # the safety ball over the safety actor's initial norm; null = headroom: rho = |phi_0|/|theta_0|
  safety_ratio: null    # rho with a fixed max_norm (null there = 0.27, the paper); must be null without max_norm
  warn_pinned_iterations: 10  # warn once when a ball acted in every optimiser step of this many iterations in a row
optim:
  lr: 1.5e-3
  fused: true           # torch's fused Adam kernel (one call for all parameters); false = the per-tensor loop
  epochs: 10
  minibatch_size: 256   # with lr_schedule linear: long runs stay in PPO's trust region (issue 31; 64 before)
  max_grad_norm: 1.0
  max_bad_steps: 3       # non-finite optimiser steps in a row (skipped, logged) before the run stops with an error
  target_kl: null        # KL early stop (SB3's target_kl): the epochs end at the first minibatch whose approximate KL > 1.5 x this
  lr_schedule: linear    # constant | linear (optim.lr decayed to 0 over the run; docs/results/issue31)
