# A remote MLflow tracking server; artifacts go where the server says.
uri: ${oc.env:MLFLOW_TRACKING_URI,http://127.0.0.1:5000}
artifacts: null
experiment: daqn-${env.name}
system_metrics: false        # true: MLflow samples CPU, memory, disk, network (and GPU) into system/* metrics
system_metrics_every: 10     # seconds between samples
