# The paper's Table 7: the same pose models under ground-truth masks and under the PVN3D-style
# segmenter's (`prgcn study segmentation`). The *-pvn3d-masks rows train nothing: they evaluate
# the model of the row they reuse, with the segmenter row's masks.
name: segmentation
title: "The segmentation used: ground-truth masks against PVN3D's segmentation"
paper_table: Table 7 (YCB-Video)
paper_dataset: YCB-Video
paper_metrics: [adds_auc, adds_below]   # ADD-S AUC, ADD-S < 2 cm
reference: prgcn-gt-masks
description: >-
  on our data: PR-GCN and DenseFusion evaluated with ground-truth masks and with masks from the
  PVN3D-style segmenter (paper: ADD-S AUC, ADD-S < 2 cm)

# as in generalization.yaml: fewer frames per step, half the evaluation samples, fp32
anchors:  # values the variants below refer to (*name)
  pvn3d_settings: &pvn3d_settings [train.batch_size=4, eval.max_samples=160, train.bf16=false]

variants:
  - name: prgcn-gt-masks
    label: PR-GCN, GT masks
    model: {base: ../demo.yaml, type: prgcn}
    paper: {adds_auc: 96.9, adds_below: 99.9}
  - name: densefusion-gt-masks
    label: DenseFusion, GT masks
    model: {base: ../models/densefusion-cpu.yaml, type: densefusion}
    paper: {adds_auc: 94.5, adds_below: 98.1}
    reference: densefusion-gt-masks
  - name: pvn3d-segmenter
    label: PVN3D (the segmenter)
    model: {type: pvn3d}
    paper: {adds_auc: 95.5, adds_below: 97.6}
    reference: pvn3d-segmenter
    settings: *pvn3d_settings
  - name: prgcn-pvn3d-masks
    label: PR-GCN, PVN3D segmentation
    paper: {adds_auc: 95.8, adds_below: 98.5}
    reuse: prgcn-gt-masks
    eval: {masks: "segmenter:{run:pvn3d-segmenter}"}
    reference: prgcn-gt-masks
  - name: densefusion-pvn3d-masks
    label: DenseFusion, PVN3D segmentation
    paper: {adds_auc: 91.8, adds_below: 92.8}
    reuse: densefusion-gt-masks
    eval: {masks: "segmenter:{run:pvn3d-segmenter}"}
    reference: densefusion-gt-masks
