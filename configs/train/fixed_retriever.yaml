# Ablation (paper Table 2, "w/o learnable retriever"): the shipped RACon config
# (configs/train/racon.yaml) with one change, the hand-set feature weights of the
# motion-matching baseline instead of the retrieval policy, a retrieval after every 10
# steps without one (every 11th step).
name: fixed_retriever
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
ppo:
  epochs: 2
  normalize_value: true
