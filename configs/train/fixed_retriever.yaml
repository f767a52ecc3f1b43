# Ablation (paper Table 2, "w/o learnable retriever"): RACon's config as racon_v3 ran it
# (4 PPO epochs, raw returns; the shipped config has changed since, docs/training.md) with
# the hand-set feature weights of the motion-matching baseline, a retrieval after every 10
# steps without one (every 11th step).
name: fixed_retriever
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
