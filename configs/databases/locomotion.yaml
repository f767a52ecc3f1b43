# Default locomotion database: walks, runs and turns from CMU (retargeted AMP clips and
# start-walk-stop BVH) and DeepMimic, mirrored left/right. Two AMP walks start from standing
# for about a second; asked for a slow walk, the learned retrieval kept re-retrieving those
# first seconds, and the reference never got to walking (session 37,
# docs/scripts/standing_starts.py), so no clip starts there.
name: locomotion
description: walks, runs and turns (CMU + DeepMimic), mirrored
stride: 5
mirror: true
no_clip_starts_s:
  cmu_55_04: 1.0
  cmu_10_04: 1.0
sources:
  - root: shared:cmu_amp
    include: ["walk/*.npz", "run/*.npz", "turn_walk/*.npz", "turn_run/*.npz"]
    format: cmu_amp
    licence: cmu
  - root: shared:cmu_bvh
    include: ["131_01.bvh", "131_02.bvh"]
    format: bvh
    licence: cmu
  - root: pybullet:data/motions
    include: ["humanoid3d_walk.txt", "humanoid3d_run.txt", "walker/*.txt"]
    format: deepmimic
    licence: deepmimic
