# The DAQN experiment, as every experiment tool reads it (run.py, probe, sheet; see config.yaml):
# collect -> pretrain an auto-encoder -> transfer its encoder -> DQN.
# The method is derived from the choices, never typed:
#   pretrain=none -> dqn;  pretrain=X transfer=all -> daqn-X;  pretrain=X transfer=first -> first-layer-X
defaults:
  - _self_
  - semantics: keras_rl    # keras_rl (what the paper ran) | standard (the corrected DQN); before env, which may override it
  - env: cartpole          # the env file also sets its paper protocol (train.steps, eval.*)
  - pretrain: all
  - objective: ae           # how the encoder learns without rewards (pretrain.objective): ae | denoising | vae | contrastive
  - transfer: all
  - agent: ${env}          # per-env DQN settings (Hydra "specializing configuration")
  - autoencoder: ${env}    # per-env auto-encoder settings
  - tracking: local
  # Optional bundles, last so that they override the choices above (none by default):
  - exploration: null      # a named exploration schedule and its warm-up over the agent's own: exploration=annealed | keras_rl
  - evaluation: null       # a named test protocol over the env's: evaluation=mnih (ALE: epsilon 0.05, 18,000 frames)
  - arm: null              # one (pretrain, transfer) pair of a comparison: arm=daqn_all
  - task: null             # one task of a study across tasks (an env and its protocol): task=acrobot (sweeps=classic_control)
  - preset: null           # a reduced protocol: preset=rps_small
  - sweeps: null           # a whole study from sweeps/: sweeps=cartpole_paper -m

seed: 0
resume: true               # the same command again continues an unfinished run from its last checkpoint and skips a finished one;
                           # false: always a new run
device: cpu                # cpu | cuda | cuda:N
threads: null              # torch intra-op threads; null = torch's default
precision: fp32            # fp32 | bf16: conv networks' training forward passes under autocast, channels-last (daqn/precision.py)
replay_storage: auto       # auto | host | device: where the replay keeps observations (auto: on a GPU when device is one); the
                           # same batches either way
compile_optimizer: false   # true: the DQN optimiser's step under torch.compile, one fused loop (RMSprop; Adam and SGD run fused
                           # kernels already); rounding-level differences, as threads

train:                     # train.steps: set by the env's protocol
  log_every: 100           # DQN steps between training-metric points
  checkpoint_every: 0      # DQN steps between training-state checkpoints; 0 = only at the end
  checkpoint_replay: true  # checkpoints carry the replay memory: a resumed run is exact (false: smaller uploads, refilled replay)

eval:                      # eval.every: set by the env's protocol
  episodes: 100            # greedy test episodes, for envs evaluated by episodes (the default evaluator)
  seed_offset: 10000       # seed k evaluates on episode seeds seed_offset + k*episodes + i: its own block, shared by its methods

video:                     # the agent at chosen evaluations (daqn/video.py): one of its test episodes as a GIF in the run's videos/
  record: false            # on in each shipped env's file (cartpole, atari, minatar, rps); for env=gym, true films an env
                           # that renders rgb_array; not part of a run's identity
  at: [first, middle, last]   # which evaluations: first | middle | last | a step at which the run evaluates
  max_frames: 600          # frames at most (the rest of the episode is played, not filmed)
  max_bytes: 3000000       # bytes at most per file: frames are thinned until it fits
  fps: 15
  hands: 12                # RPS: its one-step rounds as a strip of the evaluation's last test hands, not a video
