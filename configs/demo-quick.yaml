# `prgcn demo --quick`: the demo's pipeline in about a minute (a smoke test, nothing learnt to
# speak of): the demo's recipe on a tiny dataset, a few short epochs.
base: demo.yaml
output_dir: out/demo-quick
data:
  synth:
    num_scenes: 4
    frames_per_scene: 4
    options: {width: 320, height: 240, objects_per_frame: 3}
train:
  epochs: 3
  batch_size: 4
  prn_batch_size: 8
  schedule: {prn_epochs: 1, alternate_epochs: 1}
  time_budget_s: 45.0
  max_steps_per_epoch: 6
  checkpoint_every_steps: 0
  val_samples: 8
  optim: {warmup_steps: 4}
eval:
  max_samples: 24
