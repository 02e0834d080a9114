# @package _global_
# The paper's own settings (and the authors' where the paper is silent), reachable from every PPO-family recipe:
#   python recipes/drs_ppo.py +preset=paper      python recipes/ppo.py +preset=paper
# The recipe defaults differ where issue 9's measurements say the paper's settings do not learn here
# (docs/results.md, "What changed and why").
env:
  decision_interval: 1          # act every 0.1 s
  train_horizon: null           # train on full episodes
  constraints: [a, b, c, d]     # no lateral-safety constraint (f)
  crash_penalty: flat           # C0 = 100 whatever the impact speed
  reward: paper                 # the paper's task reward terms
loss:
  ratio_mode: paper             # DRS-PPO: each head's own ratio (Algorithm 1)
  head_weights: alpha           # DRS-PPO: task surrogate x (1 - alpha), safety x alpha
  gamma: 0.9                    # per 0.1 s step (a ~1 s horizon)
  gamma_per_second: null
  reward_scale: 1.0
  entropy_coeff: 0.01           # the kit's earlier default (the authors use none)
collector:
  num_workers: 1                # one world in process: 600-frame batches of full 0.1 s episodes
  num_worlds: 1
  frames_per_batch: 600
  total_frames: 24000           # the kit's earlier budget (the authors: 31-38k env steps)
optim:
  lr: 7.5e-4
  epochs: 3
  minibatch_size: 64
  lr_schedule: constant         # the paper keeps its learning rate
model:
  ego_skip: 0                   # the plain GCN
projection:                     # DRS-PPO only (ignored by the other recipes)
  max_norm: 12.0                # a fixed C: the safety bound 0.27 C = 3.24 is active from the first step
  safety_ratio: 0.27            # the paper's rho
