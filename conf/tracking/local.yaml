# Local MLflow store: SQLite inside the project's mlruns/ (MLflow 3 refuses the plain file store).
# MLFLOW_TRACKING_URI, when set, wins over this default; tracking.uri=... wins over both.
uri: null                    # null = $MLFLOW_TRACKING_URI, else sqlite:///<project>/mlruns/mlflow.db (whatever the working
                             # folder)
artifacts: null              # null = beside the SQLite file (<project>/mlruns/artifacts); read when an experiment is created
experiment: daqn-${env.name}
system_metrics: false        # true: MLflow samples CPU, memory, disk, network (and GPU) into system/* metrics
system_metrics_every: 10     # seconds between samples
