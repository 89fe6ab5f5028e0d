# The DAQN experiment: collect -> pretrain an auto-encoder -> transfer its encoder -> DQN.
# The method is derived from the choices, never typed:
#   pretrain=none -> dqn;  pretrain=X transfer=all -> daqn-X;  pretrain=X transfer=first -> first-layer-X
defaults:
  - _self_
  - env: cartpole          # the env file also sets its paper protocol (train.steps, eval.*)
  - pretrain: all
  - transfer: all
  - agent: ${env}          # per-env DQN settings (Hydra "specializing configuration")
  - semantics: keras_rl    # keras_rl (what the paper ran) | standard (the corrected DQN)
  - autoencoder: ${env}    # per-env auto-encoder settings
  - tracking: local

seed: 0
device: cpu                # cpu | cuda | cuda:N
threads: null              # torch intra-op threads; null = torch's default

train:
  steps: 3000              # DQN steps (auto-encoder steps are not counted, as in the paper)
  log_every: 100           # DQN steps between training-metric points
  checkpoint_every: 0      # DQN steps between training-state checkpoints; 0 = only at the end

eval:
  every: 250               # DQN steps between greedy evaluations (and one at the end)
  episodes: 100            # greedy test episodes per evaluation
  seed_offset: 10000       # seed k evaluates on episode seeds seed_offset + k*episodes + i: its own block, shared by its methods

hydra:
  searchpath:
    - file://.                 # the project root: makes sweeps/ a config group (+sweeps=NAME)
  job:
    chdir: false
  callbacks:
    sweep_parent_run:
      _target_: daqn.tracking.SweepParentRun
  help:
    app_name: DAQN
    header: |
      == DAQN: Deep Auto-encoder and Q-Network (Kimura, 2018) ==
      python run.py [group=option ...] [key=value ...]   one run
      python run.py ... -m seed=0,1,2                    a sweep (one MLflow parent run)
      Runs go to MLflow (default sqlite:///mlruns/mlflow.db); open them with
        mlflow ui --backend-store-uri sqlite:///mlruns/mlflow.db
    footer: |
      Print the resolved config with --cfg job; one group's options: --info defaults.
      Powered by Hydra (https://hydra.cc)
