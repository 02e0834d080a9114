# Counterfactual replay of a checkpoint's collisions (src/drs_torchrl/evaluation/counterfactual.py).
checkpoint: ???          # a ckpt_*.pt / last.pt
episodes: 40             # greedy episodes on validation seeds first_seed, first_seed + 1, ... (never the evaluation seeds)
first_seed: 900000
ks: [0.5, 1.0, 2.0, 3.0] # branch lead times (s) before each contact; the DCZ warning is always a branch too
tau_risk: 0.5            # the warning threshold
controllers: [policy, safety_head, hard_brake, scripted]
progress: true
torch_threads: 1
hydra:
  run:
    dir: outputs/counterfactual_${now:%Y%m%d-%H%M%S}
  job:
    chdir: false
