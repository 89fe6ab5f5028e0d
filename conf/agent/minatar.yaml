# DQN for MinAtar: the values of MinAtar's examples/dqn.py (Young & Tian 2019, Table 1; kenjyoung/MinAtar at 4241f24,
# the 1.0.15 package), each named as there.
gamma: 0.99                  # GAMMA
batch_size: 32               # BATCH_SIZE
memory: 100000               # REPLAY_BUFFER_SIZE
warmup: 5000                 # REPLAY_START_SIZE: uniform random actions until then (ours: epsilon's schedule, below)
train_interval: 1            # TRAINING_FREQ: an update every frame
target_update: 1000          # TARGET_NETWORK_UPDATE_FREQ: a hard copy every 1,000 updates (= steps here)
double_dqn: false            # its target is max_a Q_target(s', a)
delta_clip: 1.0              # f.smooth_l1_loss: Huber with threshold 1
grad_clip: null
optimizer: rmsprop           # optim.RMSprop(lr=STEP_SIZE, alpha=SQUARED_GRAD_MOMENTUM, centered=True, eps=MIN_SQUARED_GRAD)
lr: 0.00025                  # STEP_SIZE
optimizer_options:           # no momentum: examples/dqn.py never passed GRAD_MOMENTUM to RMSprop (removed upstream in
  alpha: 0.95                # 4241f24, #37: the gradient average it stood for is centered RMSprop's own) SQUARED_GRAD_MOMENTUM
  eps: 0.01                  # MIN_SQUARED_GRAD
  centered: true
exploration:
  kind: eps_greedy
  eps_start: 1.0             # EPSILON
  eps_end: 0.1               # END_EPSILON
  # FIRST_N_FRAMES: 1.0 -> 0.1 over 100k frames. MinAtar starts annealing after its 5k random frames; ours anneals
  # from step 0, over 105k steps, so epsilon reaches 0.1 at the same frame (it is 0.95 where MinAtar's is 1.0 at 5k)
  eps_steps: 105000
