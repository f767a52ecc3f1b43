# The paper's sizes (section 3.2): every network a three-layer MLP of hidden sizes
# [1024, 512] (discriminator included), Adam at 5e-5, gamma 0.97. Otherwise RACon's config
# as racon_v3 ran it (4 PPO epochs); the shipped one uses [512, 256] and 3e-4 because they
# learn faster per second on 2 CPU cores (docs/training.md gives the throughput of both).
name: paper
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
policy_hidden: [1024, 512]
critic_hidden: [1024, 512]
ppo:
  lr: 5.0e-5
disc:
  hidden: [1024, 512]
