"""What the sweeper is handed to read a study and check a job, named once for both the sweeper and its tuning
study (which the sweeper imports only when a sweep tunes: Optuna and its plots take seconds to import)."""

from collections.abc import Callable
from typing import TYPE_CHECKING

from omegaconf import DictConfig

if TYPE_CHECKING:
    import mlflow

# look(client, parent run id, experiment, design, seeds so far) -> whether every variant is decided
Look = Callable[["mlflow.MlflowClient", str, str, dict, int], bool]
# check(job config, reference) raises ConfigError on a value the job would refuse (validation.validate)
Check = Callable[[DictConfig, DictConfig], object]
