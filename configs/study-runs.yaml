# The base of every study run (`prgcn study`): the demo's dataset and training recipe, a
# per-run budget, a capped evaluation (320 samples, no plots, no BOP CSV) and no validation
# curves. Each variant sets its own model and output folder.
base: demo.yaml
train:
  # training seconds per (variant, seed): the six generalization variants x three seeds x
  # (240 s + evaluation) fit in about 80 minutes on 2 CPU cores
  time_budget_s: 240.0
  val_samples: 0
  progress: false
eval: {batch_size: 32, max_samples: 320, plots: false, bop_csv: false}
