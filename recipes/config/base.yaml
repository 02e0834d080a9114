# Shared settings of every training recipe (composed by drs_ppo.yaml, ppo.yaml, dqn.yaml, ppo_lag.yaml).
seed: 0
device: cpu
env:
  scenario: lveb        # lveb | opi | rpc | ij
  n_av: 2
  obs_mode: fused       # fused (V2V) | local
  backend: libsumo      # libsumo | traci
  horizon: null         # episode length in 0.1 s steps; null = the scenario's (LVEB: 300); evaluation plays this
  train_horizon: 140    # training episodes only (0.1 s steps): every scenario's hazard is over by 12 s, so the
                        # collector stops there (truncated, bootstrapped) and sees ~2x more hazards per frame; null = horizon
  max_nodes: null
  decision_interval: 5  # simulation steps (0.1 s) per action (action repeat: a decision every 0.5 s); 1 = the paper
  constraints: null     # action constraints of the env mask; null = all (a)-(d) + (f) lateral; [a,b,c,d] = the paper
  crash_penalty: severity  # severity (the penalty scaled by the impact speed) | flat (the whole penalty)
  reward: kit           # kit (headway, lane keeping, a crash costs more than it avoids) | paper (the paper's terms)
  kwargs: {}            # scenario overrides forwarded to the simulation core
risk:                   # DCZRiskAnnotator keyword arguments (its documented defaults for the rest)
  ttc_mask_threshold: 1.2  # mask constraint (e) of the paper (no hold / accelerate under TTC 1.2 s, the authors' value); null = off
collector:
  num_workers: 1        # 1 = in process; >1 = one SUMO process per worker (MultiSyncCollector)
  frames_per_batch: 600 # env steps per iteration over all workers (>= one horizon, so episodes are rarely cut)
  total_frames: 48000   # the frame budget (env steps = decisions of 0.5 s)
  reset_at_each_iter: true  # needed for exact resume (see docs/recipes.md)
  backend: local        # local (this machine's processes) | ray (RayCollector actors, the [ray] extra)
  ray_address: null     # backend=ray: a running cluster (auto, ray://head:10001); null = start a local instance
  ray_num_cpus: null    # CPUs of that local instance; null = num_workers
  worker_timeout_s: 300 # num_workers>1 (local): seconds a worker may take to answer (its batch, a reply); a stopped
                        # or deadlocked one then stops the run, named, after a checkpoint; null = wait forever
model:
  gcn_hidden: [64, 128]
  mlp_hidden: [128]
  ego_skip: 64          # the ego's own features beside the GCN embedding (every actor and critic); 0 = the paper's plain GCN
logger:
  backend: wandb        # wandb (always offline) | csv | none
  project: drs_torchrl
checkpoint:
  interval: 10          # iterations between checkpoints; the final one is always written
resume: null            # path of a ckpt_*.pt of this algorithm to continue
eval:
  episodes: 20          # evaluation episodes at the end of training (0 = skip); recipes/evaluate.py defaults to 200
  deterministic: true
  interval: 0           # iterations between evaluations during training (same episodes and media; 0 = final only)
  gif: true             # the first evaluation episode as <run>/media/eval_<frames>.gif (and W&B eval/episode); false = off
  gif_size: [480, 160]  # GIF pixels (width, height): downsampled, a few hundred kB
  gif_fps: 4            # frames per second (a frame per 0.5 s decision: twice real time)
  gif_max_frames: 60    # longer episodes keep this many evenly spaced frames
progress: true          # tqdm bars
torch_threads: 1
hydra:
  run:
    dir: outputs/${algorithm}_${env.scenario}_s${seed}_${now:%Y%m%d-%H%M%S}
  sweep:
    dir: multirun/${algorithm}_${env.scenario}_${now:%Y%m%d-%H%M%S}
    subdir: s${seed}
  job:
    chdir: false
