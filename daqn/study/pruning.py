"""A tuning trial's job reports its evaluations to its Optuna trial and stops when the pruner says its
curve is hopeless (`tune.pruner`, the same for every arm of a study).

The sweeper (hydra_plugins/daqn_study_sweeper/_tuning.py) gives each trial job `tune.trial`: its study,
its trial and which of the tuning seeds it runs. Each seed reports on its own steps (seed i's step s is
the trial's step i * (train.steps + 1) + s), so the pruner compares a seed's curve with the other
trials' curves of the same seed at the same step. What it reports is the objective of the curve so far
(for `auc`, its mean height up to this step), the score the trial would get if it ended here: one
evaluation alone is mostly noise early on (on CartPole, 9 to 11 for nearly every trial at step 250),
and a pruner reading single points stops trials by chance. Before `tune.prune_after` of its steps no
trial is pruned. The first job of a trial that is pruned marks it, and the trial's other jobs stop
at their next evaluation.
"""

import math
from collections.abc import Callable, Iterable

import optuna
from omegaconf import DictConfig

from daqn.errors import ConfigError
from daqn.study import tune
from daqn.tracking.runs import Stopped

PRUNED_AT = "pruned_at"  # the trial's user attribute: the trial step at which one of its jobs was pruned


class Pruned(Stopped):
    """This trial job's curve is behind the others' at the same step: its run ends KILLED, tagged `pruned`."""


def pruner(name: str) -> optuna.pruners.BasePruner:
    if name == "median":  # after 5 finished trials; from which step on: `tune.prune_after` (watched)
        return optuna.pruners.MedianPruner(n_startup_trials=5)
    if name == "halving":
        return optuna.pruners.SuccessiveHalvingPruner()
    if name == "none":
        return optuna.pruners.NopPruner()
    raise ConfigError(f"tune.pruner={name}; valid: {', '.join(tune.PRUNERS)}")


def watched(
    log_metrics: Callable[[dict, int], None],
    cfg: DictConfig,
    tracking_uri: str,
    logged: Callable[[str], Iterable[tuple[int, float]]] = lambda metric: (),
) -> Callable[[dict, int], None]:
    """`log_metrics`, reporting the curve of the headline metric so far to the job's trial at each evaluation (a
    tuning trial's job only, with a pruner), raising Pruned when the trial should stop. `logged(metric)`: the
    (step, value) points a resumed run had logged before its kill, so that its curve so far is whole."""
    trial_of = cfg.tune.trial
    if trial_of is None or cfg.tune.pruner == "none":
        return log_metrics
    storage = optuna.storages.RDBStorage(tune.storage_url(cfg, tracking_uri))
    study = optuna.load_study(study_name=str(trial_of.study), storage=storage, pruner=pruner(str(cfg.tune.pruner)))
    number = int(trial_of.number)  # the storage's id of the trial, found through its public API
    trial_id = storage.get_trial_id_from_study_id_trial_number(storage.get_study_id_from_name(study.study_name), number)
    trial = optuna.trial.Trial(study, trial_id)
    steps = int(cfg.train.steps)
    place = list(trial_of.seeds).index(int(cfg.seed))  # the trial's seeds' curves are reported one after another
    offset, metric, objective = place * (steps + 1), str(cfg.env.headline_metric), cfg.tune.objective
    warmup = max(1, math.ceil(float(cfg.tune.prune_after) * steps))  # step 0 is the untrained network's
    curve = dict(logged(metric))

    def log(metrics: dict, step: int) -> None:
        log_metrics(metrics, step)
        if metric not in metrics:
            return
        curve[step] = float(metrics[metric])  # a resumed run logs again what it logged after its last checkpoint
        if not warmup <= step < steps:  # at its last evaluation a trial has spent its budget: a result, never pruned
            return
        marks = [t.user_attrs for t in study.get_trials(deepcopy=False) if t.number == number]  # read fresh: a sibling's
        if marks and PRUNED_AT in marks[0]:
            raise Pruned(f"another seed of its trial was pruned at trial step {marks[0][PRUNED_AT]}")
        so_far = tune.curve_score(sorted((s, v) for s, v in curve.items() if s <= step), objective)
        trial.report(so_far, offset + step)
        if trial.should_prune():
            trial.set_user_attr(PRUNED_AT, offset + step)
            raise Pruned(f"{objective} of {metric} {so_far:.4g} up to step {step} is behind the other trials'")

    return log
