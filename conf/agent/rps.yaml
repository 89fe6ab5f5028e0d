# DQN for the rock-paper-scissors game (paper Sec. III-C): SGD lr 0.001, replay 1000,
# batch 32, epsilon-greedy, mean squared error. Every value applies equally to dqn and daqn.
gamma: 0.99                  # irrelevant here: every round is a terminal one-step episode
batch_size: 32
memory: 1000
warmup: 1000                 # keras-rl's DQNAgent default (nb_steps_warmup): training starts once the 1,000-slot replay is full
train_interval: 1
target_update: 1000          # ours; no effect on one-step episodes (targets never bootstrap)
double_dqn: true
delta_clip: .inf             # the paper's MSE: keras-rl's delta_clip=inf loss 0.5 * x^2
grad_clip: null
optimizer: sgd
lr: 0.001
exploration:                 # the paper says only "epsilon-greedy": keras-rl's DQNAgent default, a fixed 0.1 from step 0
  kind: eps_greedy           # (EpsGreedyQPolicy(eps=0.1)); exploration=annealed gives our earlier 1.0 -> 0.1 over 10%
  eps_start: 0.1
  eps_end: 0.1
  eps_steps: 1
