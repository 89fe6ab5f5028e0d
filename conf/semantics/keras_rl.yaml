# DQN as keras-rl 0.3–0.4 (2017) runs it, which the paper used; the semantics copied are the same across them (rl/core.py,
# rl/agents/dqn.py, rl/memory.py).
# Each option can be flipped on its own (semantics.init=torch) for an ablation; the run's
# `semantics` tag then names the preset and what differs from it (keras_rl+init=torch).
name: keras_rl
episode_end_update: true     # fit() runs backward(0, terminal=False) after every episode end: one padding
                             # entry in the replay and one more training step (RPS: two updates per game step)
timelimit_terminal: true     # an episode cut by the time limit is stored as terminal: its target does not bootstrap
sampling: keras_rl           # keras_rl: distinct indices, never the newest transition, padding redrawn; uniform: with replacement
init: keras                  # keras: Glorot-uniform weights, zero biases (Dense, Conv2D, Conv2DTranspose); torch: PyTorch's
                             # defaults
