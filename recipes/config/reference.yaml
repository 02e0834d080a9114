# Reference drivers (scripted look-ahead rule, SUMO's driver model, keep speed) on the fixed evaluation seeds.
scenario: lveb           # used when scenarios is empty
scenarios: []            # e.g. [lveb, opi, rpc, ij]
drivers: [scripted, sumo, keep]
episodes: 200            # the fixed evaluation seeds of the scenario
n_av: 2
env_kwargs: {}           # forwarded to make_env; add keys with +env_kwargs.horizon=100 or +env_kwargs.lead_gap=[10,22]
stem: reference
progress: false
torch_threads: 1
hydra:
  run:
    dir: outputs/reference_${now:%Y%m%d-%H%M%S}
  job:
    chdir: false
