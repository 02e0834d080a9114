# Training curves: {label: glob of run folders}, one logged metric, mean and 95 % CI band over seeds.
runs: ???
metric: train/task_return
ylabel: null
title: null
out: curves.png
hydra:
  run:
    dir: outputs/plot_${now:%Y%m%d-%H%M%S}
  job:
    chdir: false
