# python run.py: one DAQN run (or a sweep with -m) on the experiment config (experiment.yaml).
defaults:
  - experiment
  - _self_

hydra:
  searchpath:
    - file://${oc.env:DAQN_ROOT,.}   # the project root (daqn.cli sets it): makes sweeps/ a config group from any folder
  job:
    name: run
    chdir: false
  callbacks:
    sweep_parent_run:
      _target_: daqn.tracking.sweep.SweepParentRun
  help:
    app_name: DAQN
    header: ${daqn_help:}
    footer: |
      Print the resolved config with --cfg job; the defaults tree with --info defaults.
      Powered by Hydra (https://hydra.cc)
