# python run.py: one DAQN run (or a sweep with -m) on the experiment config (experiment.yaml).
# _self_ first: what this file sets (launch.*, hydra.*) are defaults that the experiment's groups,
# sweeps/ above all (launch.parallel, hydra.sweeper.params), override.
defaults:
  - _self_
  - experiment
  - override hydra/launcher: joblib   # a sweep's jobs in parallel here; ray, submitit_local, submitit_slurm elsewhere
  - override hydra/sweeper: study     # Hydra's basic sweeper, sequential with study.until=decided (conf/hydra/sweeper)

# What each job of a sweep asks of its launcher (daqn/cli.py LAUNCH maps these onto each plug-in's own fields);
# sweeps set them, the command line overrides them. Not part of a run's identity (resume).
launch:
  parallel: ${daqn_cores:}     # joblib: jobs at a time on this machine (default: one per core, each on its share of the cores);
                               # submitit: jobs of the array at a time
  cpus: 1                      # cores per job (ray, submitit); `threads` sets torch's own count
  gpus: 0                      # GPUs per job (ray, submitit); pair with device=cuda
  mem_gb: 8                    # memory per job (ray, submitit)
  timeout_min: 720             # submitit: wall-clock limit per job; a job that hits it is requeued and resumes
  sweep: ${daqn_sweep_token:}  # drawn once per sweep, the same in all its jobs: how they find its parent run
  seeds_per_process: 1         # a sweep's seeds of one variant trained K at a time in one process, their updates batched
                               # (daqn/dqn/lockstep.py); the same runs as one by one, within rounding
  group: null                  # set by the sweeper: the seeds this job trains in lockstep (its `seed` is the first)

# What a sweep's terminal shows (daqn/cli.py as_sweep_job). Not part of a run's identity.
log:
  verbose: false               # false: one line per finished job ([k/N], its result, the sweep's ETA), each job's full log
                               # in its folder's run.log and MLflow; true: every job's lines in the terminal as well

# How a sweep grows into a study (daqn/study/plan.py). Not part of a run's identity.
study:
  extend: null                 # a finished sweep's parent run id: this sweep's jobs join that study (more seeds, same protocol)
  until: null                  # decided: seeds in batches of `batch` until every variant is decided, at most `max_seeds`
  batch: 5
  max_seeds: 40
  spending: obrien_fleming     # how a sequential study spends its 5% error over its looks: obrien_fleming | pocock

# A tuning study per arm before the test (daqn/study/tune.py; the sweeper runs it). Not part of a run's identity.
tune:
  trials: null                 # Optuna trials per arm (TPE), the same for every arm; null: no tuning
  seeds: [100, 101, 102]       # every trial runs on these; the sweep's own seeds (seed=...) are the test seeds: never the same
  objective: auc               # auc: the evaluation curve's mean height (how fast it learns) | final: its last value
  space: null                  # setting -> {low: L, high: H} (log: true | step: S) or {choices: [...]}; plain DQN skips
                               # autoencoder.* and pretrain.*
  per_round: 1                 # trials asked per arm before their jobs run together (the launcher's parallelism)
  untuned: true                # also test every arm at the defaults on the same seeds: the verdict without tuning beside
  name: default                # a new name starts a new study beside the one these settings would resume
  storage: null                # Optuna's database; null: mlruns/optuna.db beside a local store (a server: give its own)
  pruner: none                 # none | median | halving: a trial whose curve is behind the others' at the same step stops
                               # (Optuna's pruners on each evaluation; the same for every arm); a pruned trial is never a result
  prune_after: 0.25            # no trial is pruned before this fraction of its steps; the pruner compares the objective
                               # of each curve so far (auc: its mean height up to the step), not a single evaluation
  tested: false                # set by the sweeper on a test job: the space's keys are its method's tuned choice, not the protocol
  trial: null                  # set by the sweeper on a trial's job: {study, number, seeds} for the pruner

# How a sweep's verdict is read (analysis/verdict.py). Not part of a run's identity, nor of a sweep's.
analysis:
  effect: null                 # a difference in the metric (10), or a speed-up (1.25x): the verdict names the seeds that would detect it (null: the measured one)
  threshold: null              # the steps-to and speed-up threshold (null: the paper's, RPS 0.9 wins; else 90% of the best variant's mean)
  margin: null                 # methods within +-margin count as equivalent (a sequential study stops on it; null: never)

hydra:
  searchpath:
    - file://${oc.env:DAQN_ROOT,.}   # the project root (daqn.cli sets it): makes sweeps/ a config group from any folder
  job:
    name: run
    chdir: false
  callbacks:
    sweep_parent_run:
      _target_: daqn.study.sweep_run.SweepParentRun
      report: analysis.report.sweep_report   # the sweep's verdict, table and figures, imported when it ends
