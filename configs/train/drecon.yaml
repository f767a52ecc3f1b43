# Baseline, DReCon-style (Bergamin et al. 2019): motion matching with hand-set feature
# weights feeds a tracking controller; the reward is tracking only (the reference terms of
# eq. 2 plus the joint-angle pose term), no goal term and no discriminator prior (the
# discriminator is still trained and logged, but carries no weight).
name: drecon
env:
  num_envs: 256
  databases: [locomotion, cartwheel]
  database_probs: [0.8, 0.2]
  learnable_retriever: false
  goals:
    fresh_start_prob: 0.3
    database_switch_prob: 0.5
horizon: 32
iterations: 5000
max_wall_s: 7080
snapshot_every_s: 900
gamma: 0.97
policy_hidden: [512, 256]
critic_hidden: [512, 256]
rewards:
  ctrl_goal: 0.0
  ctrl_ref: 1.0
  ctrl_prior: 0.0
  ref_terms: {ref_height: 0.1, ref_rot: 0.2, ref_avel: 0.1, ref_loc: 0.3, ref_pose: 0.3}
