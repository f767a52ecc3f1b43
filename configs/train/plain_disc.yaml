# Ablation (paper Table 2, "w/o RA discriminator", Fig. 7): the shipped RACon config
# (configs/train/racon.yaml) with one change, a plain state-transition discriminator on
# (s_t, s_t+1) instead of the retrieval-augmented one on (s_t, s_t+1, s~_t+2).
name: plain_disc
env:
  num_envs: 256
  pd_reference_weight: 0.5
  action_scale_rad: 0.8
  databases: [locomotion, cartwheel]
  database_probs: [0.8, 0.2]
  learnable_retriever: true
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
retrieval_hidden: [256, 128]
ppo:
  epochs: 2
  normalize_value: true
disc:
  retrieval_augmented: false
