# The paper's Table 5: the ablation of PRN and MMF-GCN (`prgcn study ablation`). Every row is
# the demo's small PR-GCN (configs/demo.yaml), with or without its parts.
name: ablation
title: Ablation of PRN and MMF-GCN
paper_table: Table 5 (Linemod)
paper_dataset: Linemod
paper_metrics: [add_or_adds_accuracy]   # ADD(-S) < 0.1 d
reference: dgcnn-baseline
description: "the DGCNN baseline, + PRN, + MMF-GCN, the full PR-GCN (paper: ADD(-S) on Linemod)"
variants:
  - name: dgcnn-baseline
    label: baseline (DGCNN)
    model: {base: ../demo.yaml, type: dgcnn-baseline, use_prn: false}
    paper: {add_or_adds_accuracy: 94.8}
  - name: baseline+prn
    label: baseline + PRN
    model: {base: ../demo.yaml, type: dgcnn-baseline, use_prn: true}
    paper: {add_or_adds_accuracy: 96.8}
  - name: baseline+mmfgcn
    label: baseline + MMF-GCN
    model: {base: ../demo.yaml, type: prgcn, use_prn: false}
    paper: {add_or_adds_accuracy: 96.9}
  - name: prgcn
    label: PR-GCN (PRN + MMF-GCN)
    model: {base: ../demo.yaml, type: prgcn}
    paper: {add_or_adds_accuracy: 98.9}
