# DQN as modern libraries (Stable-Baselines3, CleanRL) run it: the corrected algorithm.
# Each option can be flipped on its own; see keras_rl.yaml for what the paper's code did.
name: standard
episode_end_update: false    # one environment step, at most one training step; no padding entries
timelimit_terminal: false    # a time-limit end is a truncation: its target still bootstraps
sampling: uniform            # uniform with replacement over every stored transition
init: torch                  # PyTorch's default initialisation (Kaiming-uniform-like weights, random biases)
