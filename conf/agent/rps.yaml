# DQN for the rock-paper-scissors game (paper Sec. III-C): SGD lr 0.001, replay 1000,
# batch 32, epsilon-greedy, mean squared error. Every value applies equally to dqn and daqn.
gamma: 0.99                  # irrelevant here: every round is a terminal one-step episode
batch_size: 32
memory: 1000
warmup: 100                  # ours: keras-rl's default 1000 would fill the whole replay first
train_interval: 1
target_update: 1000          # ours; no effect on one-step episodes (targets never bootstrap)
double_dqn: true
delta_clip: .inf             # the paper's MSE: keras-rl's delta_clip=inf loss 0.5 * x^2
grad_clip: null
optimizer: sgd
lr: 0.001
exploration:
  kind: eps_greedy
  eps_start: 1.0             # ours: the paper gives no schedule
  eps_end: 0.1               # keras-rl's EpsGreedyQPolicy default
  eps_steps: 20000           # ours: 10% of the 200k-step protocol
