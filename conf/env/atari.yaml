# @package _global_
# Atari Breakout as the paper runs it (Kimura 2018, Sec. III-B); preprocessing as Mnih et al. 2015
# and keras-rl's examples/dqn_atari.py (daqn/envs/atari.py).
env:
  name: atari
  headline_metric: eval/reward   # what the paper reports; the MLflow comparison view shows it
  game: breakout                 # any ALE game (ale-py ships every ROM): env.game=pong plays it with this same
                                 # preprocessing and protocol, which the paper fixed for Breakout only
  id: ${daqn_atari_id:${env.game}}   # daqn/Breakout-v0 (BreakoutDeterministic-v4's emulator settings, preprocessed), or
                                     # daqn/Atari-v0 for another game
  plugin: daqn.envs.atari.Atari  # what the pipeline asks of this env (daqn/envs/plugin.py)
  screen_size: 88                # paper: 88x88 (changed from Mnih's 84 for the auto-encoder)
  frame_stack: 4                 # Mnih 2015: the last 4 frames; the replay stores each frame once
  noop_max: 30                   # Mnih 2015: up to 30 no-op actions at the start of a game
  terminal_on_life_loss: false   # keras-rl's example: a game ends at game over only
  fire_on_reset: false           # keras-rl's example: the agent learns to serve (Baselines' FireResetEnv serves for it)
  clip_rewards: true             # Mnih 2015: training rewards clipped to [-1, 1]; evaluation scores unclipped
  max_episode_steps: 27000       # ours: 108k emulator frames (30 minutes), ALE v5's cap
  corpora: [all]
  corpus_samples: 100000         # paper: 100k frames of a random policy
  collect_envs: 8                # vector envs that collect the random-policy corpus
  network:
    input_scale: 0.00392156862745098   # uint8 pixels -> [0, 1] (keras-rl: /255 per batch)
    decoder_output: sigmoid
    # How the decoder undoes a convolution. The paper's run name (dense, reshape, 3 x (up-sample, conv), conv) reads
    # as `upsample` (Keras' UpSampling2D, nearest, then a conv), which is why 84 became 88; ours is `transposed`
    # (a transposed convolution per layer, exact sizes restored), the mirror every env shares.
    decoder: transposed
    # The encoder's convolutions: `valid` (no padding, Mnih's and keras-rl's example: 88 -> 21 -> 9 -> 7) or `same`
    # (Keras' padding="same": 88 -> 22 -> 11 -> 11, so three x2 up-samplings from 11x11 give back 88 exactly, the
    # other half of the run-name reading above). Default `valid`: the paper says it uses Mnih's network unchanged
    # (Sec. III-B), and `same` widens the dense layer's input from 3,136 to 7,744 for plain DQN too.
    padding: valid
    encoder:                     # Mnih 2015's conv stack; the decoder mirrors it
      - {kind: conv, filters: 32, kernel: 8, stride: 4}    # 88 -> 21
      - {kind: conv, filters: 64, kernel: 4, stride: 2}    # 21 -> 9 (one row dropped: the mirror restores it)
      - {kind: conv, filters: 64, kernel: 3, stride: 1}    # 9 -> 7
      - {kind: dense, units: 512}

train:
  steps: 1250000                 # paper: Breakout scores reported at 1.25M DQN steps
  log_every: 1000
  checkpoint_every: 50000
  checkpoint_replay: false       # ours: a full replay is 7.2 GiB; a resumed game refills it instead of uploading it each time

video:
  record: true                   # the agent's test episodes in the run (daqn/video.py)

eval:
  every: 50000                   # ours: points of the score curve
  episodes: 20                   # paper: 20 test episodes
  epsilon: 0.0                   # greedy, as keras-rl's test() from v0.3.0 on (GreedyQPolicy; the example's value_test=.05
                                 # is dead code there); eval.epsilon=0.05 is what v0.2.x did (it tested with the training policy)
