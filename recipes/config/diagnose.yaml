# Safety diagnostics of a checkpoint: risk, alpha, actions and the safety-reward signal before collisions.
checkpoint: ???          # a ckpt_*.pt / last.pt
episodes: 50             # evaluation episodes (fixed evaluation seeds)
window: 6                # env steps before a collision that are inspected (decisions of 0.5 s at the recipe default: 3 s)
tau_risk: 0.5            # the high-risk threshold
deterministic: true
progress: true
torch_threads: 1
hydra:
  run:
    dir: outputs/diagnose_${now:%Y%m%d-%H%M%S}
  job:
    chdir: false
