# Default cartwheel database. Every CMU capture of a cartwheel here loses its hand-stand phase
# to capture glitches (the skeleton solve swaps a thigh's twist by half a turn in one frame,
# and the knees and toes jump with it): the pipeline cuts those frames, and what is left of
# each CMU cartwheel is its run-up or its landing. The AMP cartwheel clip and DeepMimic's are
# whole cartwheels. 144_01 (raw BVH, our own retargeting) adds five more run-ups and
# landings; 90_02's raw BVH is the capture of cmu_90_02 again and is left out.
name: cartwheel
description: cartwheels (CMU 90_02-04, 144_01, the AMP cartwheel clip; DeepMimic), mirrored
stride: 3
mirror: true
sources:
  - root: shared:cmu_amp
    include:
      - cartwheel/cmu_90_02.npz
      - cartwheel/cmu_90_03.npz
      - cartwheel/cmu_90_04.npz
      - cartwheel/cartwheel.npz
    format: cmu_amp
    licence: cmu
  - root: shared:cmu_bvh
    include: ["144_01.bvh"]
    format: bvh
    skeleton: cmu31
    licence: cmu
  - root: pybullet:data/motions
    include: ["humanoid3d_cartwheel.txt"]
    format: deepmimic
    licence: deepmimic
