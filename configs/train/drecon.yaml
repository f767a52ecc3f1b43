# Baseline, DReCon-style (Bergamin et al. 2019): motion matching with hand-set feature
# weights feeds a tracking controller; the reward is tracking only (the reference terms of
# eq. 2 plus the joint-angle pose term), no goal term and no discriminator prior (the
# discriminator is still trained and logged, but carries no weight). The PD targets and PPO
# settings are the shipped RACon config's (half the reference's next pose plus 0.8 rad per
# unit action; 2 epochs, value normalisation), so only the retriever and the reward differ.
name: drecon
env:
  num_envs: 256
  pd_reference_weight: 0.5
  action_scale_rad: 0.8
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
ppo:
  epochs: 2
  normalize_value: true
