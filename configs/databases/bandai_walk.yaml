# Bandai Namco locomotion, walks of every style (dataset-1 and dataset-2). Non-commercial
# licence: built into the user cache for scale tests and benchmarks, never committed.
name: bandai_walk
description: Bandai Namco walks, all styles (non-commercial, not committed)
stride: 5
mirror: true
sources:
  - root: shared:bandai/bandai-locomotion.zip
    include: ["dataset-2/dataset-2_walk_*.bvh", "dataset-1/dataset-1_walk_*.bvh", "dataset-1/dataset-1_walk-back_*.bvh", "dataset-1/dataset-1_walk-left_*.bvh", "dataset-1/dataset-1_walk-right_*.bvh"]
    format: bvh
    skeleton: bandai22
    licence: bandai
