# The shipped RACon config: both policies and the retrieval-augmented discriminator,
# trained jointly; databases alternate at random (locomotion 80 %, cartwheel 20 %).
# Since session 8: 2 PPO epochs instead of 4 (1.27x the samples/s), value normalisation
# and a smaller retrieval policy. Since session 13 (racon_pb5d): PD
# targets at half the reference's next pose plus 0.8 rad per unit action, which stays up
# sooner per sample than targets on the pose (docs/training.md, sessions 11-13). Since
# session 17, speed-balanced episode starts. The model shipped since session 35 is staged
# from this config with env.torque_limit_scale=1.5 in every stage (models/racon/README.md);
# the ablations and baselines use the humanoid as modelled, as this file does.
name: racon
env:
  num_envs: 256
  pd_reference_weight: 0.5
  action_scale_rad: 0.8
  databases: [locomotion, cartwheel]
  database_probs: [0.8, 0.2]
  learnable_retriever: true
  # Since session 17 (racon_sb, shipped in sessions 19-26): episode starts drawn evenly over 0.5 m/s
  # speed bands, so fast starts (where most falls were) are trained as often as walking.
  spawn_speed_balanced: true
  goals:
    fresh_start_prob: 0.3  # as a game spawns: the stick points anywhere
    database_switch_prob: 0.5  # half the goal changes redraw the database (80:20 mix kept)
horizon: 32
iterations: 5000
max_wall_s: 7080  # the issue's 2 h on 2 cores, less start-up and checkpoint writes
snapshot_every_s: 900  # weights kept every 15 min of training: evaluations along the run
gamma: 0.97
policy_hidden: [512, 256]
critic_hidden: [512, 256]
retrieval_hidden: [256, 128]  # the retrieval policy's action is 24 weights and a flag
ppo:
  epochs: 2  # the update was 77 % of an iteration with 4
  normalize_value: true  # keeps the critic's loss from spiking late in a run (racon_vn)
