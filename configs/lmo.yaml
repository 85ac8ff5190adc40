# LM-O recipe: train PR-GCN on RGB-D frames generated from the 8 real Linemod-Occluded meshes,
# within a 60-minute CPU budget, then evaluate on the 40 real LM-O frames of ../shared.
#
#   prgcn train --config configs/lmo.yaml
#   prgcn render-depth ../shared/data/bop/lmo data/lmo_completed     # depth + masks from GT
#   prgcn eval out/lmo/model.pt --data data/lmo_completed --split test --output out/lmo/eval-real
#
# Paths are relative to the folder the commands run in (the repository root). The training
# frames are generated once into the cache folder (~/.cache/prgcn_modules/datasets) from
# data.synth below: 640 x 480 with the Linemod focal length, 6 of the 8 objects per scene so
# that they occlude one another, tabletop views from 0.5-1.2 m. This is synthetic training
# only on a CPU budget: its numbers are not comparable to the paper's Table 3 (real training
# images, days on a GPU).
output_dir: out/lmo
model:
  num_refined: 128          # M (paper 512)
  num_refined_samples: 64   # S (paper 100)
  k: 16                     # (paper 30)
  fused_channels: [256, 256]
  texture_size: 32          # crops resized to 32 x 32: one cheap texture-encoder call per batch
  head: coordinates         # dense object coordinates + rigid fit (docs/engine.md, Learning)
  translation: offset       # each point votes for the object's origin
  coordinate_weight: 10.0   # the dense terms lead; ADD through the fit follows
  point_colour: true
  colour_skip: true         # each point's colour also at the pose head
data:
  preset: lmo               # the LM-O class order, names and symmetric objects (eggbox, glue)
  num_points: 100
  num_model_points: 200
  num_gt_points: 256
  synth:
    num_scenes: 200
    frames_per_scene: 8
    seed: 0
    options:
      models_dir: ../shared/data/bop/lmo/models
      width: 640
      height: 480
      objects_per_frame: 6
      workers: 2
train:
  epochs: 100000            # the budget ends the run
  max_steps_per_epoch: 100
  batch_size: 16
  prn_batch_size: 16
  time_budget_s: 3600
  checkpoint_every_steps: 0
  keep_last: 2
  val_samples: 96
  bf16: true                # bfloat16 autocast (AMX): 1.7x the fp32 steps
  optim:
    lr: 0.001
    schedule: cosine
    warmup_steps: 50
    grad_clip_norm: 10.0
eval:
  batch_size: 32
