# The cartwheel database's motions that end on their feet (derived by the project: a
# selection of `cartwheel.yaml`'s sources). 14 of its 22 motions end mid-roll, 52-133 degrees
# from upright, where a capture glitch cut the hand-stand: followed as references, they
# leave a character upside down with nothing but a retrieval to go on. What is left: the
# DeepMimic cartwheel (whole), the AMP clip's roll and landing, and 90_02's landing, mirrored.
name: cartwheel_landed
description: cartwheel motions that end upright (the AMP clip, 90_02's landing; DeepMimic), mirrored
stride: 3
mirror: true
max_end_tilt_deg: 30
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
