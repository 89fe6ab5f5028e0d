"""MLflow tracking, generic: nothing here knows DAQN's vocabulary (daqn.study) or its networks.

store       where the store is (tracking.uri), a client on it, finding runs and their files
provenance  where a run comes from: MLflow's source fields, the git commit, the overrides
runs        one MLflow run: tags, params, buffered metrics, artifacts, data sets, a model; its upload
offline     the journal a run writes while its store does not answer
claim       one job trains a shared result while the others wait for it (heartbeat leases)
manifest    a checkpoint's step and SHA-256
sweep       a job's view of its multirun: its parent run, membership tags, a sweep's identity
ui          how experiments and runs read in MLflow's UI: kind, saved views, descriptions, links
"""
