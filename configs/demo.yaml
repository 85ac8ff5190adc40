# The demo's recipe (`prgcn demo`; also `prgcn train --config demo`): a small but complete PR-GCN
# (PRN, MMF-GCN, texture encoder, pose heads) on small images, trained on its time budget.
# Epochs are short (max_steps_per_epoch) so that the validation curve has points, and there are
# more of them than the budget allows, so the budget ends the run. Each choice below was
# measured (docs/engine.md, "Learning in a CPU budget").
output_dir: out/demo
model:
  num_refined: 128            # M (paper 512): 16 coarse, 32 mid, 128 fine points
  num_refined_samples: 64     # FPS samples of the refined cloud (paper 100)
  k: 16                       # graph neighbours (paper 30)
  fused_channels: [256, 256]  # T widths (d = 256)
  texture_size: 32            # every crop resized to 32 x 32: one cheap encoder call per batch
  head: coordinates           # dense object coordinates + rigid fit (engine.md, Learning)
  translation: offset         # each point votes for the object's origin
  coordinate_weight: 10.0     # the dense terms lead; ADD through the fit follows
  point_colour: true          # each point's own pixel colour beside the texture features
  colour_skip: true           # and beside the fused features at the pose head
data:
  preset: builtin             # the built-in objects' names (box, can, ...) in every table
  num_points: 100             # N as the paper
  num_model_points: 200
  num_gt_points: 256
  synth:                      # generated once into the cache (data.root unset)
    num_scenes: 100           # 75 train scenes x 8 frames x 4 objects = 2,400 samples
    frames_per_scene: 8
    seed: 0
    options: {width: 320, height: 240, objects_per_frame: 4}
train:
  epochs: 1000                # more than the budget allows: the budget ends the run
  max_steps_per_epoch: 40     # an "epoch" of 640 samples, then a validation point
  batch_size: 16
  prn_batch_size: 16
  time_budget_s: 450.0        # stop after the step that crosses it, then evaluate
  checkpoint_every_steps: 0   # at epoch ends and at the budget
  keep_last: 1
  log_every_steps: 10
  val_samples: 96
  # bfloat16 autocast where the CPU computes it natively: 1.7x the fp32 steps with AMX; on a
  # CPU without (AVX2 only) it is emulated and 10x slower, so fp32 there
  bf16: auto
  optim: {lr: 0.001, schedule: cosine, warmup_steps: 40, grad_clip_norm: 10.0}
eval:
  batch_size: 32
