# The paper's Table 8: PRN's loss at one resolution or three (`prgcn study prn-loss`). Every row
# is the demo's small PR-GCN (configs/demo.yaml).
name: prn-loss
title: "PRN's loss: single- and multi-resolution"
paper_table: Table 8 (YCB-Video)
paper_dataset: YCB-Video
paper_metrics: [adds_auc, adds_below]   # ADD-S AUC, ADD-S < 2 cm
reference: no-prn
description: >-
  without PRN, PRN-SR (Chamfer at the finest resolution only), PRN-MR (multi-resolution, the
  paper's) (paper: ADD-S AUC, ADD-S < 2 cm)
variants:
  - name: no-prn
    label: w/o PRN
    model: {base: ../demo.yaml, type: prgcn, use_prn: false}
    paper: {adds_auc: 94.0, adds_below: 97.1}
  - name: prn-sr
    label: PRN-SR
    model: {base: ../demo.yaml, type: prgcn, single_resolution: true}
    paper: {adds_auc: 94.6, adds_below: 96.6}
  - name: prn-mr
    label: PRN-MR
    model: {base: ../demo.yaml, type: prgcn}
    paper: {adds_auc: 95.8, adds_below: 98.5}
