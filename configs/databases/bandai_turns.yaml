# Bandai Namco walking turns of every style (dataset-2). Non-commercial: not committed.
name: bandai_turns
description: Bandai Namco walk-turn-left/right, all styles (non-commercial, not committed)
stride: 5
mirror: true
sources:
  - root: shared:bandai/bandai-locomotion.zip
    include: ["dataset-2/dataset-2_walk-turn-*.bvh"]
    format: bvh
    skeleton: bandai22
    licence: bandai
