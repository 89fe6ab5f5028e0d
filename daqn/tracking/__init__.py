"""MLflow tracking, one job a module.

naming      the derived method and variant names, the keys a sweep varies
store       where the store is (tracking.uri), a client on it, finding runs and their files
provenance  where a run comes from: MLflow's source fields, the git commit, the overrides
runs        one MLflow run: tags, params, buffered metrics, artifacts, data sets, its model
offline     the journal a run writes while its store does not answer, and its upload
claim       one job trains a shared auto-encoder while the others wait for it
sweep       the Hydra callback that gives a multirun its parent run (and its analysis), and a job's view of it
ui          how experiments and runs read in MLflow's UI: kind, descriptions, the comparison view, links
datasets    data sets as MLflow records, digests that are their cache keys
models      the greedy policy as an MLflow model, and policies back by URI, run id or file
"""
