# DQN for Breakout: the paper keeps "all other parameters the same as Mnih 2015"; these are
# keras-rl's examples/dqn_atari.py values (what the paper's Keras code would have run).
gamma: 0.99
batch_size: 32
memory: 1000000              # keras-rl: SequentialMemory(limit=1000000, window_length=4)
warmup: 50000                # keras-rl: nb_steps_warmup=50000
train_interval: 4
target_update: 10000         # hard copy every 10k steps
double_dqn: true             # keras-rl 0.3–0.4 (2017) default
delta_clip: 1.0              # Huber loss with threshold 1
grad_clip: null
optimizer: adam
lr: 0.00025
exploration:
  kind: eps_greedy
  eps_start: 1.0             # keras-rl: LinearAnnealedPolicy from 1.0 ...
  eps_end: 0.1               # ... to 0.1 ...
  eps_steps: 1000000         # ... over 1M steps
