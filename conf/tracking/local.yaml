# Local MLflow store: SQLite inside mlruns/ (MLflow 3 refuses the plain file store).
# MLFLOW_TRACKING_URI, when set, wins over this default; tracking.uri=... wins over both.
uri: null                    # null = $MLFLOW_TRACKING_URI or sqlite:///<project>/mlruns/mlflow.db
artifacts: null              # null = <project>/mlruns/artifacts (for a local store)
experiment: daqn-${env.name}
