# @package _global_
# CartPole as the paper runs it (Kimura 2018, Sec. III-A).
env:
  name: cartpole
  headline_metric: eval/reward   # what the paper reports; the MLflow comparison view shows it
  id: daqn/CartPole300-v1       # gymnasium's CartPole-v1 dynamics, capped at 300 steps as the paper's figure (not v1's 500)
  plugin: daqn.envs.cartpole.CartPole   # what the pipeline asks of this env (daqn/envs/plugin.py)
  # The paper's "> 15 deg" is the wording of gym's web page at the time; gym's CartPole code, which
  # the paper ran, ended episodes at 12 deg (as gymnasium's still does). We run what the code ran;
  # env.angle_limit_deg=15 gives the paper's wording.
  angle_limit_deg: 12
  max_episode_steps: 300     # paper: maximum reward 300
  corpora: [all]             # pretraining corpora this env can provide (besides none)
  corpus_samples: 10000      # paper: 10k random-policy steps
  collect_envs: 8            # vector envs that collect the random-policy corpus
  network:
    input_scale: 1.0         # observations are fed as they are
    decoder_output: linear   # reconstruct raw (unbounded) observations
    decoder: transposed        # how the decoder undoes a convolution: transposed | upsample (see conf/env/atari.yaml)
    encoder:                 # paper Fig. 2: three hidden ReLU layers; 16 units as keras-rl's example
      - {kind: dense, units: 16}
      - {kind: dense, units: 16}
      - {kind: dense, units: 16}

train:
  steps: 3000                # paper reports the reward at 3k DQN steps

eval:
  every: 250                 # ours: the paper's curve points are not given
  episodes: 100              # paper: 100 test episodes

video:
  record: true               # the agent's test episodes in the run (daqn/video.py), drawn with OpenCV (daqn/envs/cartpole.py)
