# Baseline, AMP (Peng et al. 2021): the goal reward plus an adversarial motion prior on
# state transitions (a plain discriminator on (s_t, s_t+1)); no retrieval reaches the
# controller: it sees no reference, its PD targets are the zero pose + 0.8 rad * action,
# and nothing ends an episode for straying from a reference. Database frames still start
# episodes (reference state initialisation), as in AMP. PPO as in the shipped RACon config
# (2 epochs, value normalisation).
name: amp
env:
  num_envs: 256
  databases: [locomotion, cartwheel]
  database_probs: [0.8, 0.2]
  learnable_retriever: false
  reference_in_control: false
  action_scale_rad: 0.8
  max_ref_height_gap_m: 100.0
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
  ctrl_goal: 0.5
  ctrl_ref: 0.0
  ctrl_prior: 0.5
ppo:
  epochs: 2
  normalize_value: true
disc:
  retrieval_augmented: false
