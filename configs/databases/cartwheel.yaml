# Default cartwheel database: CMU 90_02-04 (retargeted AMP clips) and DeepMimic's cartwheel.
name: cartwheel
description: cartwheels (CMU 90_02-04 + DeepMimic), mirrored
stride: 3
mirror: true
sources:
  - root: shared:cmu_amp
    include: ["cartwheel/cmu_90_02.npz", "cartwheel/cmu_90_03.npz", "cartwheel/cmu_90_04.npz"]
    format: cmu_amp
    licence: cmu
  - root: pybullet:data/motions
    include: ["humanoid3d_cartwheel.txt"]
    format: deepmimic
    licence: deepmimic
