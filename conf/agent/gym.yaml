# DQN for any gymnasium env (env=gym): ours, after CleanRL's dqn.py defaults where the family has no paper.
gamma: 0.99
batch_size: 128              # CleanRL
memory: 10000                # CleanRL buffer_size
warmup: 1000                 # ours (CleanRL's learning_starts is 10,000 of 500,000 steps)
train_interval: 10           # CleanRL train_frequency
target_update: 500           # CleanRL target_network_frequency: a hard copy every 500 steps
double_dqn: false            # CleanRL: plain DQN targets
delta_clip: .inf             # CleanRL: MSE
grad_clip: null
optimizer: adam
lr: 0.00025                  # CleanRL learning_rate
exploration:
  kind: eps_greedy           # CleanRL: 1.0 -> 0.05 over half the steps
  eps_start: 1.0
  eps_end: 0.05
  eps_steps: 25000
