# The paper's Table 6: PRN and MMF-GCN inside other frameworks (`prgcn study generalization`).
name: generalization
title: Generalization of PRN and MMF-GCN to other frameworks
paper_table: Table 6 (YCB-Video)
paper_dataset: YCB-Video
paper_metrics: [adds_auc, adds_below]   # ADD-S AUC, ADD-S < 2 cm
reference: densefusion
description: >-
  six variants: DenseFusion-style and PVN3D-style hosts with and without PRN / MMF-GCN
  (paper: ADD-S AUC, ADD-S < 2 cm)

# A scene step (a whole 320 x 240 frame) costs several object steps, and scene evaluation
# clusters votes per frame: fewer frames per step and half the evaluation samples. fp32: bf16
# autocast of the PointNet++ branch runs (tested) but its speed on CPU is not measured.
# The PVN3D-style host's defaults (PVN3DPoseConfig) are CPU-sized (n_scene 2,048).
anchors:  # values the variants below refer to (*name)
  pvn3d_settings: &pvn3d_settings [train.batch_size=4, eval.max_samples=160, train.bf16=false]

variants:
  - name: densefusion
    label: DenseFusion
    model: {base: ../models/densefusion-cpu.yaml, type: densefusion}
    paper: {adds_auc: 93.1, adds_below: 96.8}
  - name: densefusion+prn
    label: DenseFusion w/ PRN
    model: {base: ../models/densefusion-cpu.yaml, type: densefusion+prn}
    paper: {adds_auc: 94.1, adds_below: 97.2}
  # With MMF-GCN, its nodes also get each point's colour (PR-GCN's point_colour), and the
  # coordinate head reads MMF-GCN's 256 channels unprojected (the study's head): at 320 steps,
  # seed 0, DenseFusion w/ MMF-GCN went from 14.0 to 34.8 % ADD(-S) < 0.1 d, w/ both from 18.7
  # to 22.7 (docs/studies.md).
  - name: densefusion+mmfgcn
    label: DenseFusion w/ MMF-GCN
    model: {base: ../models/densefusion-cpu.yaml, type: densefusion+mmfgcn, point_colour: true}
    paper: {adds_auc: 93.5, adds_below: 97.2}
  - name: densefusion+both
    label: DenseFusion w/ PRN + MMF-GCN
    model: {base: ../models/densefusion-cpu.yaml, type: densefusion+both, point_colour: true}
    paper: {adds_auc: 94.9, adds_below: 98.1}
  - name: pvn3d
    label: PVN3D
    model: {type: pvn3d}
    paper: {adds_auc: 95.5, adds_below: 97.6}
    reference: pvn3d
    settings: *pvn3d_settings
  - name: pvn3d+mmfgcn
    label: PVN3D w/ MMF-GCN
    model: {type: pvn3d+mmfgcn}
    paper: {adds_auc: 96.2, adds_below: 98.4}
    reference: pvn3d
    settings: *pvn3d_settings
