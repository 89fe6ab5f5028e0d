"""Data sets as MLflow records: a run's Dataset column and inputs, each with what it was read from
and a digest that is its cache key (an image set's disk cache entry, a corpus's part of the
auto-encoder reuse key), so two runs that read the same data show the same digest."""

import json
from dataclasses import dataclass, field

from mlflow.entities import Dataset, DatasetInput, InputTag
from mlflow.utils.mlflow_tags import MLFLOW_DATASET_CONTEXT


@dataclass(frozen=True)
class Record:
    name: str  # e.g. rps-images, cartpole-all
    digest: str
    source: str  # a path, or how it was made (the embedded generator, a random policy on an env)
    profile: dict = field(default_factory=dict)  # counts and shapes, as the UI shows them
    context: str = "training"  # training | pretraining | evaluation

    def as_input(self) -> DatasetInput:
        kind = "local" if self.source.startswith("/") else "code"
        dataset = Dataset(self.name, self.digest, kind, json.dumps({"uri": self.source}), profile=json.dumps(self.profile))
        return DatasetInput(dataset, tags=[InputTag(MLFLOW_DATASET_CONTEXT, self.context)])
