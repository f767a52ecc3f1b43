# The shipped RACon config: both policies and the retrieval-augmented discriminator,
# trained jointly; databases alternate at random (locomotion 80 %, cartwheel 20 %).
name: racon
env:
  num_envs: 256
  databases: [locomotion, cartwheel]
  database_probs: [0.8, 0.2]
  learnable_retriever: true
horizon: 32
iterations: 3000
gamma: 0.97
policy_hidden: [512, 256]
critic_hidden: [512, 256]
