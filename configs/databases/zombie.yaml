# The plug-in set the paper registers at test time: CMU zombie walks 104_41 and 104_43,
# imported from the raw CMU BVH through the cmu31 skeleton mapping.
name: zombie
description: zombie walks (CMU 104_41, 104_43), mirrored
stride: 5
mirror: true
sources:
  - root: shared:cmu_bvh
    include: ["104_41.bvh", "104_43.bvh"]
    format: bvh
    skeleton: cmu31
    licence: cmu
