"""The policy as an MLflow model from code (MLflow's "models from code"): this file is the model,
and the trained weights are the artifact `qnetwork`, a qnetwork.pt read with weights only
(daqn.policy.files.load_policy). Nothing is unpickled: MLflow loads this file and calls `load_context`.
`predict(observations)` returns the greedy actions, as the env's action indices."""

import mlflow
import numpy as np
import torch
from mlflow.pyfunc import PythonModel

from daqn.policy.files import load_policy


class GreedyPolicyModel(PythonModel):
    def load_context(self, context) -> None:
        self.qnet = load_policy(context.artifacts["qnetwork"])

    # np.ndarray: a hint MLflow accepts without inferring a schema from it (the logged signature is the
    # observations'), which also silences its "Add type hints to the predict method" warning in every job
    def predict(self, context, model_input: np.ndarray, params=None) -> np.ndarray:
        with torch.no_grad():
            return self.qnet(torch.as_tensor(np.ascontiguousarray(model_input))).argmax(dim=1).numpy()


mlflow.models.set_model(GreedyPolicyModel())
