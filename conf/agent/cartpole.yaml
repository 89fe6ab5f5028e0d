# DQN for CartPole: keras-rl's examples/dqn_cartpole.py, which the paper's setting follows
# (Adam, Boltzmann exploration). Every value applies equally to dqn and daqn.
gamma: 0.99
batch_size: 32
memory: 50000
warmup: 10                   # train when step > warmup (keras-rl nb_steps_warmup)
train_interval: 1
target_update: 0.01          # >= 1: hard copy every N steps; < 1: soft update with tau after each update
double_dqn: true             # keras-rl 0.3–0.4 (2017) default
delta_clip: .inf             # Huber threshold; inf = 0.5 * x^2
grad_clip: null              # ours: no gradient-norm clipping (keras-rl has none)
optimizer: adam              # adam | sgd | rmsprop
lr: 0.001
exploration:
  kind: boltzmann            # boltzmann | eps_greedy
  tau: 1.0
  clip: [-500.0, 500.0]
