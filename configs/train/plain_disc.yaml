# Ablation (paper Table 2, "w/o RA discriminator", Fig. 7): RACon's config as racon_v3 ran
# it (4 PPO epochs, raw returns, a [512, 256] retrieval policy; the shipped config has
# changed since, docs/training.md) with a plain state-transition discriminator on
# (s_t, s_t+1) instead of (s_t, s_t+1, s~_t+2).
name: plain_disc
env:
  num_envs: 256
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
disc:
  retrieval_augmented: false
