# A tiny budget for tests: the real loop, a few iterations.
name: smoke
env:
  num_envs: 16
  databases: [locomotion, cartwheel]
  database_probs: [0.5, 0.5]
horizon: 8
iterations: 2
policy_hidden: [32, 32]
critic_hidden: [32, 32]
ppo:
  minibatch: 64
  epochs: 1
disc:
  hidden: [32, 32]
  minibatch: 64
  updates: 1
checkpoint_every: 1
