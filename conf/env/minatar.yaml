# @package _global_
# MinAtar (Young & Tian 2019): five Atari-like games on a 10x10 grid, one binary channel per kind of object
# (daqn/envs/minatar.py). The full protocol is the MinAtar paper's: 5M frames (one frame a DQN step), its network.
# Use: python run.py env=minatar env.game=seaquest pretrain=all   (a CPU study: python run.py sweeps=minatar_small -m)
# MinAtar runs MinAtar's loop (examples/dqn.py): one update per frame, transitions only, PyTorch's initialisation;
# semantics=keras_rl (the paper's loop) stays an explicit choice.
defaults:
  - override /semantics: standard

env:
  name: minatar
  headline_metric: eval/reward    # greedy test return; MinAtar's figures plot train/return_last100 (analysis.games --measure)
  game: breakout                  # asterix | breakout | freeway | seaquest | space_invaders
  id: ${daqn_minatar_id:${env.game}}   # daqn/MinAtar-<Game>-v0
  plugin: daqn.envs.minatar.MinAtar    # what the pipeline asks of this env (daqn/envs/plugin.py)
  sticky_action_prob: 0.1         # minatar/environment.py Environment(sticky_action_prob=0.1), as its paper ran
  difficulty_ramping: true        # minatar/environment.py Environment(difficulty_ramping=True), as its paper ran
  minimal_action_set: false       # MinAtar's paper and results use all 6 actions (its README); true: its v1 ids' minimal sets
  max_episode_steps: 100000       # ours: MinAtar has no time limit; this only stops a test episode of a policy that never ends
                                  # one
  corpora: [all]
  corpus_samples: 100000          # ours: random-policy frames, as many as the MinAtar replay holds
  collect_envs: 8                 # vector envs that collect the random-policy corpus
  network:
    input_scale: 1.0              # observations are 0/1 already
    decoder_output: sigmoid       # reconstructs binary channels
    decoder: transposed
    padding: valid
    encoder:                      # MinAtar's examples/dqn.py QNetwork: a quarter of Mnih's widths
      - {kind: conv, filters: 16, kernel: 3, stride: 1}    # 10 -> 8
      - {kind: dense, units: 128}

train:
  steps: 5000000                  # MinAtar examples/dqn.py NUM_FRAMES: 5M frames
  log_every: 10000
  checkpoint_every: 250000
  checkpoint_replay: true         # 100k transitions of 10x10xn uint8: a few MiB

video:
  record: true                   # the agent's test episodes in the run (daqn/video.py)

eval:
  every: 250000                   # ours: 20 points of the learning curve
  episodes: 30                    # ours: greedy test episodes per point; MinAtar reports training returns, which every run
                                  # logs beside them (train/return_last100: the last 100 training episodes, epsilon 0.1)
