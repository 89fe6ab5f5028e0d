"""MLflow tracking, one job a module.

naming      the derived method and variant names, the keys a sweep varies
store       where the store is (tracking.uri), a client on it, finding runs and their files
provenance  where a run comes from: the git commit, the command-line overrides
runs        one MLflow run: tags, params, buffered metrics, artifacts
sweep       the Hydra callback that gives a multirun its parent run, and a job's view of it
"""
