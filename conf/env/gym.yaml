# @package _global_
# Any registered gymnasium env with discrete actions (daqn/envs/generic.py): python run.py env=gym env.id=Acrobot-v1
# Its spaces choose the network: vectors the dense `vector_network`, images (HxWxC) the convolutional `image_network`.
# No paper fixes this family's protocol: every value below is ours (CleanRL's and rl-zoo's DQN settings where they
# have one), and all are overridable.
env:
  name: gym                    # the family: its runs' env tag and experiment (daqn-gym); params hold env.id
  headline_metric: eval/reward
  id: CartPole-v1              # any registered id, or module:EnvId (gymnasium imports the module, which registers it)
  plugin: daqn.envs.generic.Gym
  kwargs: {}                   # passed to gym.make, e.g. env.kwargs.continuous=false
  wrappers: []                 # gymnasium wrappers applied in order, each a _target_ with its arguments, e.g.
                               # [{_target_: gymnasium.wrappers.TimeAwareObservation}]
  max_episode_steps: null      # null: the env's own time limit
  image:                       # for image observations (HxWxC), applied after env.wrappers: gymnasium's own wrappers
    size: null                 # ResizeObservation to size x size (or [height, width]); null: as the env gives them
    grayscale: false           # GrayscaleObservation (one channel)
    frame_stack: 1             # FrameStackObservation of the last N frames, stacked on the channels
  corpora: [all]               # random-policy observations of the env
  corpus_samples: 10000        # ours
  collect_envs: 8              # vector envs that collect the random-policy corpus
  vector_network:              # ours: rl-zoo's DQN network for classic control (two layers of 64, ReLU); its input is
                               # scaled by the inverse of the space's largest finite bound (1 where one is infinite)
    decoder_output: linear
    decoder: transposed
    encoder:
      - {kind: dense, units: 64}
      - {kind: dense, units: 64}
  image_network:               # ours: Mnih 2015's convolutions, valid padding, for images of about 84 pixels (at least
                               # 36: env.image.size resizes them); uint8 pixels scaled to [0, 1]
    decoder_output: sigmoid
    decoder: transposed
    padding: valid
    encoder:
      - {kind: conv, filters: 32, kernel: 8, stride: 4}
      - {kind: conv, filters: 64, kernel: 4, stride: 2}
      - {kind: conv, filters: 64, kernel: 3, stride: 1}
      - {kind: dense, units: 512}
  network: null                # settled from the spaces before the job runs (its config and params show the choice)

train:
  steps: 50000                 # ours
  log_every: 500
  checkpoint_every: 10000

eval:
  every: 2500                  # ours: 21 points of the curve
  episodes: 20                 # ours
