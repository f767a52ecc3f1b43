# Bandai Namco runs and dashes of every style. Non-commercial: not committed.
name: bandai_run
description: Bandai Namco runs and dashes, all styles (non-commercial, not committed)
stride: 5
mirror: true
sources:
  - root: shared:bandai/bandai-locomotion.zip
    include: ["dataset-2/dataset-2_run_*.bvh", "dataset-1/dataset-1_run_*.bvh", "dataset-1/dataset-1_dash_*.bvh"]
    format: bvh
    skeleton: bandai22
    licence: bandai
