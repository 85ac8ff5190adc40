# The DenseFusion-style host, CPU-sized, with PRN / MMF-GCN parts of the demo's PR-GCN sizes
# (the same M, k, d). The studies' DenseFusion-style rows start from this model section
# (`model: {base: ../models/densefusion-cpu.yaml, type: densefusion+prn}`); as a run recipe,
# `prgcn train --config models/densefusion-cpu` trains it on the default generated data.
#
# Its RGB branch is CPU-sized as the demo's: every crop resized to 32 x 32 (one encoder call per
# batch instead of one per crop size) and the PR-GCN texture encoder's widths (DenseFusion:
# 512 / 1024 / 256, 64, 64): 26 samples/s against 9 as DenseFusion's (2 cores, fp32).
# Its pose head is the CPU recipe's (docs/adapters.md, "The CPU recipe"): DenseFusion's
# per-point hypotheses learnt no rotation in the budget (ADD(-S) < 0.1 d 2.5 % after ~430
# steps); the host's features through the dense coordinate head, each point's colour beside
# them and the geometry centred in 0.1 m units reached 32.4 % against the baseline's 0 % in 320.
model:
  type: densefusion
  head: coordinates
  colour_skip: true
  coordinate_weight: 10.0
  xyz_scale: 0.1
  texture_size: 32
  texture_pyramid_channels: 128
  texture_psp_channels: 256
  texture_up_channels: [128, 64]
  num_refined: 128
  num_refined_samples: 64
  k: 16
  fused_channels: [256, 256]
  prn_latent_channels: 512
  prn_fc_channels: 512
  prn_code_channels: 256
