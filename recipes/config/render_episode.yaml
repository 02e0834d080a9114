# Render one evaluation episode of each checkpoint, stacked into one GIF (same seed, deterministic actions).
checkpoints: ???         # e.g. '[<runs>/final_drs_s0/checkpoints/last.pt, <runs>/final_cppo_s0/checkpoints/last.pt]'
labels: null             # panel names, e.g. '[DRS-PPO, CPPO]'; null: the checkpoints' algorithm names
seed_index: 0            # index into the scenario's fixed evaluation seeds (evaluation_seeds(scenario, 200))
seed: null               # an explicit episode seed instead of seed_index
out: docs/img/episode.gif
fps: 4                   # one frame per decision (0.5 s at decision_interval 5): 4 fps = twice real time
size: [900, 300]         # pixels (width, height) of each panel
trajectories: true       # draw the paths driven so far
follow: 90               # camera on the AVs, a view this many metres wide; null: the whole scene every frame
deterministic: true      # arg-max actions, like the evaluation
overrides: {env.horizon: null}  # stored-config overrides; null horizon = the full scenario horizon, as evaluated
still: true              # also write <out stem>_last.png, the last stacked frame
wandb_run_dir: null      # a folder: log the GIF to an offline W&B run there (WANDB_MODE=offline)
wandb_project: drs_torchrl
torch_threads: 1
hydra:
  run:
    dir: outputs/render_${now:%Y%m%d-%H%M%S}
  job:
    chdir: false
