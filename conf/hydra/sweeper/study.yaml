# The sweeper of every multirun (hydra_plugins/daqn_study_sweeper): Hydra's basic one, and with
# study.until=decided a sequential study whose looks the analysis takes (analysis/report.py sweep_look), and with
# tune.trials=N a tuning study per arm whose values are checked as a job checks them (daqn/validation.py validate).
_target_: hydra_plugins.daqn_study_sweeper.study_sweeper.StudySweeper
max_batch_size: null
params: null
look:
  _target_: analysis.report.sweep_look
  _partial_: true
check:
  _target_: daqn.validation.validate
  _partial_: true
