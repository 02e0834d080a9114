# Evaluate checkpoints on a scenario's fixed evaluation seeds and aggregate over training seeds.
checkpoints: []          # checkpoint paths or glob patterns, e.g. '[multirun/*/s*/checkpoints/last.pt]'
episodes: 200            # evaluation episodes per checkpoint (the fixed evaluation seeds of the scenario)
scenario: null           # evaluate on another scenario than the one trained on (reference rows alone: the scenario)
from_runs: []            # runs.json files of earlier evaluations to aggregate (no re-evaluation)
reference: []            # reference-driver rows on the same seeds: any of [scripted, sumo, keep]
scenarios: []            # reference rows alone (no checkpoints): these scenarios, e.g. [lveb, opi, rpc, ij]
n_av: 2                  # AVs of the reference-driver rows
env_kwargs: {}           # reference rows: forwarded to make_env, e.g. +env_kwargs.horizon=100 or +env_kwargs.lead_gap=[10,22]
deterministic: true      # arg-max / greedy actions
overrides: {}            # stored-config overrides, e.g. {env.horizon: 100}
confidence: 0.95         # Student-t interval over training seeds
stem: results            # output files <stem>.md/.json/.csv in the output dir
progress: true
torch_threads: 1
hydra:
  run:
    dir: outputs/evaluate_${now:%Y%m%d-%H%M%S}
  job:
    chdir: false
