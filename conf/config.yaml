# python run.py: one DAQN run (or a sweep with -m) on the experiment config (experiment.yaml).
# _self_ first: what this file sets (launch.*, hydra.*) are defaults that the experiment's groups,
# sweeps/ above all (launch.parallel, hydra.sweeper.params), override.
defaults:
  - _self_
  - experiment
  - override hydra/launcher: joblib   # a sweep's jobs in parallel here; ray, submitit_local, submitit_slurm elsewhere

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

hydra:
  searchpath:
    - file://${oc.env:DAQN_ROOT,.}   # the project root (daqn.cli sets it): makes sweeps/ a config group from any folder
  job:
    name: run
    chdir: false
  callbacks:
    sweep_parent_run:
      _target_: daqn.study.sweep_run.SweepParentRun
      report:                  # the sweep's verdict, table and figures, when it ends (analysis/report.py)
        _target_: analysis.report.sweep_report
        _partial_: true
  help:
    app_name: DAQN
    header: ${daqn_help:}
    footer: |
      Print the resolved config with --cfg job; the defaults tree with --info defaults.
      Powered by Hydra (https://hydra.cc)
