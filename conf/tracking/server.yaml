# A remote MLflow tracking server; artifacts go where the server says.
uri: ${oc.env:MLFLOW_TRACKING_URI,http://127.0.0.1:5000}
artifacts: null
experiment: daqn-${env.name}
