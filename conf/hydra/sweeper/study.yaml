# The sweeper of every multirun (hydra_plugins/daqn_study_sweeper): Hydra's basic one, and with
# study.until=decided a sequential study whose looks the analysis takes (analysis/report.py sweep_look).
_target_: hydra_plugins.daqn_study_sweeper.study_sweeper.StudySweeper
max_batch_size: null
params: null
look:
  _target_: analysis.report.sweep_look
  _partial_: true
