# The methods of docs/results.md: each is a config of the one trainer (racon train CONFIG).
# role: method (Table 1), ablation (Table 2), baseline (Table 1).
methods:
  - name: racon
    label: RACon (ours)
    role: method
    config: configs/train/racon.yaml, then stages (models/racon/README.md)
    checkpoint: models/racon/last.safetensors
    paper: {trate: 0.44, len: 99.69}
    note: "the staged model shipped since session 38 (docs/training.md; its weights since session 37), on a humanoid with every torque limit x1.5 (env.torque_limit_scale): 1 h of the shipped config from scratch and 10 minutes more on locomotion alone at the paper's learning rate with more weight on the goal (its walking and retrieval, kept frozen from then on), 25 minutes on landed cartwheels for a cartwheel_landed controller of its own, 13 minutes of that controller on both databases with switches (racon_t3m, iteration 4,200), 2 minutes of a retrieval policy of its own for the locomotion queries, rewarded for the goal alone (racon_q4, iteration 4,270), and 2 minutes more of it rewarded for the character's velocity instead of its reference's (racon_c3, iteration 4,356), each stage chosen by a rule committed before it ran; 35.7 M samples, 6,720 s in all; served since session 38 with its locomotion queries leading the character's speed (env.query_speed_gain_by_database locomotion 1.0, written by racon retune, the weights unchanged; a project extension chosen after training); evaluated on the locomotion set as committed since session 37 (no clip starts in the first second of its two standing-start walks). Its cartwheels are on the cartwheel_landed set (results/eval/racon/database_switch_cartwheel_landed.json: 1 of 50 falls in the segment, none after switching back); on the full cartwheel set below it does not cartwheel. Evaluated with the retrieve flag drawn, as in training (session 13). The one-budget comparison uses racon_pb5d's snapshot at 5.94 M samples (iteration 724): the config the ablations and baselines share, before session 17's speed-balanced starts"
    curves: curves/racon_pb5d
  - name: fixed_retriever
    label: RACon w/o learnable retriever
    role: ablation
    config: configs/train/fixed_retriever.yaml
    checkpoint: models/fixed_retriever/last.safetensors
    paper: {trate: 8.71, len: 91.54}
    note: "trained from scratch to 725 iterations (5.94 M samples), the budget of the shipped run's snapshot at iteration 724, with the shipped config's settings except where the method differs (session 14; docs/scripts/methods.sh train fixed_retriever 725it)"
  - name: plain_disc
    label: RACon w/o RA discriminator
    role: ablation
    config: configs/train/plain_disc.yaml
    checkpoint: models/plain_disc/last.safetensors
    paper: {trate: 4.37, len: 95.37}
    note: "trained from scratch to 725 iterations (5.94 M samples), the budget of the shipped run's snapshot at iteration 724, with the shipped config's settings except where the method differs (session 14; docs/scripts/methods.sh train plain_disc 725it)"
  - name: drecon
    label: DReCon-style
    role: baseline
    config: configs/train/drecon.yaml
    checkpoint: models/drecon/last.safetensors
    paper: {trate: 28.06, len: 82.98}
    note: "trained from scratch to 725 iterations (5.94 M samples), the budget of the shipped run's snapshot at iteration 724, with the shipped config's settings except where the method differs (session 14; docs/scripts/methods.sh train drecon 725it)"
  - name: amp
    label: AMP
    role: baseline
    config: configs/train/amp.yaml
    checkpoint: models/amp/last.safetensors
    paper: {trate: 5.0, len: 96.01}
    note: "trained from scratch to 725 iterations (5.94 M samples), the budget of the shipped run's snapshot at iteration 724, with the shipped config's settings except where the method differs (session 14; docs/scripts/methods.sh train amp 725it). Its controller sees no reference: the reference figures of its rows (MVE of s_retr, the reference's tilt) are of the clip the environment retrieves beside it, which it never follows"
