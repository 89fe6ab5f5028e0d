"""A tuning study, checked before anything runs: each arm of a sweep gets the same number of Optuna
trials over the same search space (`tune.space`) on the same tuning seeds (`tune.seeds`), scored by
the same objective; then every arm runs at its own best configuration on the sweep's seeds, which
the tuning never saw.

The sweeper (hydra_plugins/daqn_study_sweeper) runs the trials through the configured launcher; this
module says what a trial is: its search space, its score from the runs' logged curves, the Optuna
storage, and whether a stored study may be resumed.
"""

import difflib
import itertools
import json
import math
import uuid
from dataclasses import dataclass
from pathlib import Path

import mlflow
import optuna
from omegaconf import DictConfig, OmegaConf
from optuna.distributions import BaseDistribution, CategoricalDistribution, FloatDistribution, IntDistribution

from daqn.errors import ConfigError
from daqn.paths import json_digest

PRUNERS = ("none", "median", "halving")  # daqn.study.pruning builds them
OBJECTIVES = ("auc", "final")  # the curve's mean height (how fast it learns) | its last value
TAG = "tuning"  # JSON on a tuned sweep's parent run: the budget, the seeds, each arm's best configuration
ARM_TAG = "tune.arm"  # on a tuning parent run: the arm whose trials it holds
ROLE_TAG = "tune.role"  # trials | untuned
STUDY_TAG, TRIAL_TAG = "optuna.study", "optuna.trial"  # on a tuning trial's DQN run: which Optuna trial it ran
# Sections only a pretraining arm reads: a plain DQN arm leaves their keys out of its space.
PRETRAINING_SECTIONS = ("autoencoder.", "pretrain.")


@dataclass(frozen=True)
class Dimension:
    """One key of the search space: a float or int range (`log`: sampled on a log scale; `step`: a
    grid), or a list of choices."""

    key: str
    low: float | None = None
    high: float | None = None
    log: bool = False
    step: float | None = None
    choices: tuple | None = None

    def distribution(self) -> BaseDistribution:
        if self.choices is not None:
            return CategoricalDistribution(list(self.choices))
        assert self.low is not None and self.high is not None
        if isinstance(self.low, int) and isinstance(self.high, int) and (self.step is None or isinstance(self.step, int)):
            return IntDistribution(self.low, self.high, log=self.log, step=self.step or 1)
        return FloatDistribution(float(self.low), float(self.high), log=self.log, step=self.step)

    def ends(self) -> list:
        """The values a check must accept for every trial to be runnable: the choices, or the range's ends."""
        return list(self.choices) if self.choices is not None else [self.low, self.high]

    def as_json(self) -> dict:
        if self.choices is not None:
            return {"choices": list(self.choices)}
        return {"low": self.low, "high": self.high, "log": self.log, "step": self.step}


@dataclass(frozen=True)
class Tuning:
    """What `tune.*` asks for: `trials` per arm over `space` on `seeds`, scored by `objective` on `metric`."""

    trials: int
    seeds: tuple[int, ...]
    objective: str
    space: tuple[Dimension, ...]
    metric: str
    name: str
    per_round: int
    untuned: bool
    pruner: str
    prune_after: float

    def space_for(self, pretrains: bool) -> tuple[Dimension, ...]:
        return tuple(d for d in self.space if pretrains or not d.key.startswith(PRETRAINING_SECTIONS))

    def settings(self) -> dict:
        """What a stored study must share with this one to be resumed by it."""
        return {
            "trials": self.trials,
            "seeds": list(self.seeds),
            "objective": self.objective,
            "metric": self.metric,
            "pruner": self.pruner,
            "prune_after": self.prune_after,
            "space": {d.key: d.as_json() for d in self.space},
        }


def seed_span(seeds) -> str:
    """`100–102` for a run of consecutive seeds, else the list."""
    ordered = sorted(int(s) for s in seeds)
    if len(ordered) > 2 and ordered == list(range(ordered[0], ordered[-1] + 1)):
        return f"{ordered[0]}–{ordered[-1]}"
    return ", ".join(map(str, ordered))


def tuning(config: DictConfig) -> Tuning | None:
    """The tuning `config` asks for (None: no tuning), each value checked (ConfigError naming it and what is valid).
    Whether each range's values can run is the sweeper's check (`validation.validate` at its ends)."""
    if OmegaConf.select(config, "tune.trials") is None:
        return None
    tune = config.tune
    trials = tune.trials
    if not isinstance(trials, int) or isinstance(trials, bool) or trials < 1:
        raise ConfigError(f"tune.trials={trials}: it must be a whole number of trials per arm, at least 1 (or null: no tuning)")
    if tune.objective not in OBJECTIVES:
        raise ConfigError(f"tune.objective={tune.objective}; valid: {', '.join(OBJECTIVES)}")
    seeds = tuple(OmegaConf.to_container(tune.seeds)) if OmegaConf.is_list(tune.seeds) else (tune.seeds,)  # type: ignore[arg-type]
    if not seeds or any(not isinstance(s, int) or isinstance(s, bool) or s < 0 for s in seeds):
        raise ConfigError(f"tune.seeds={list(seeds)}: it must be a list of seeds (whole numbers, 0 or more), e.g. [100,101,102]")
    per_round = tune.per_round
    if not isinstance(per_round, int) or per_round < 1:
        raise ConfigError(f"tune.per_round={per_round}: it must be a whole number of trials, at least 1")
    space = tuple(_dimension(config, key, spec) for key, spec in (tune.space or {}).items())
    if not space:
        raise ConfigError(
            "tune.space is empty: name at least one setting to tune, e.g. "
            "tune.space='{agent.lr: {low: 1e-4, high: 1e-2, log: true}}'"
        )
    if tune.pruner not in PRUNERS:
        raise ConfigError(f"tune.pruner={tune.pruner}; valid: {', '.join(PRUNERS)}")
    after = tune.prune_after
    if not isinstance(after, (int, float)) or isinstance(after, bool) or not 0 <= after < 1:
        raise ConfigError(
            f"tune.prune_after={after}: it must be the fraction of a trial's steps before which it is never "
            "pruned, at least 0 and below 1 (e.g. 0.25)"
        )
    return Tuning(
        trials,
        seeds,
        str(tune.objective),
        space,
        str(config.env.headline_metric),
        str(tune.name),
        per_round,
        bool(tune.untuned),
        str(tune.pruner),
        float(after),
    )


def _dimension(config: DictConfig, key: str, spec) -> Dimension:
    if OmegaConf.select(config, key, default="__missing__") == "__missing__" or key.startswith(("tune.", "hydra.", "seed")):
        leaves = [k for k in _keys(OmegaConf.to_container(config, resolve=False)) if not k.startswith(("hydra", "tune"))]
        near = difflib.get_close_matches(key, leaves, n=3, cutoff=0.6)
        raise ConfigError(f"tune.space: {key} is not a setting one can tune" + (f"; nearest: {', '.join(near)}" if near else ""))
    given = OmegaConf.to_container(spec, resolve=True) if OmegaConf.is_config(spec) else spec
    if not isinstance(given, dict) or not ({"choices"} <= given.keys() or {"low", "high"} <= given.keys()):
        raise ConfigError(f"tune.space.{key}={given}: give {{low: L, high: H}} (with log: true or step: S) or {{choices: [...]}}")
    unknown = set(given) - {"low", "high", "log", "step", "choices"}
    if unknown:
        raise ConfigError(f"tune.space.{key}: {', '.join(sorted(unknown))} is not a field; valid: low, high, log, step, choices")
    if "choices" in given:
        choices = given["choices"]
        if not isinstance(choices, list) or not choices:
            raise ConfigError(f"tune.space.{key}.choices={choices}: it must be a non-empty list")
        return Dimension(key, choices=tuple(choices))
    low, high, log, step = given["low"], given["high"], bool(given.get("log", False)), given.get("step")
    numbers = [v for v in (low, high, step) if v is not None]
    if any(not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v) for v in numbers):
        raise ConfigError(f"tune.space.{key}: low, high and step must be finite numbers (low={low}, high={high}, step={step})")
    if not low < high:
        raise ConfigError(f"tune.space.{key}: low={low} must be below high={high}")
    if log and (low <= 0 or step is not None):
        raise ConfigError(f"tune.space.{key}: a log scale needs low > 0 and no step (low={low}, step={step})")
    return Dimension(key, low, high, log, step)


def _keys(node, prefix: str = "") -> list[str]:
    if isinstance(node, dict):
        return [k for key, value in node.items() for k in _keys(value, f"{prefix}.{key}" if prefix else str(key))]
    return [prefix]


def study_key(given: dict[str, str]) -> str:
    """What a tuning study tunes, whatever its budget and test seeds: a sweep's given settings less how it is
    launched, read and tuned and which seeds it tests on. The same key and `tune.name` resume one study."""
    kept = {
        k: v
        for k, v in given.items()
        if k != "seed" and not k.startswith(("hydra.", "hydra/", "launch.", "analysis.", "study.", "tune."))
    }
    return json_digest(kept)[:12]


def check_seeds(tuning_seeds, test_seeds) -> None:
    """The tuning never sees a test seed."""
    shared = sorted(set(tuning_seeds) & set(test_seeds))
    if shared:
        raise ConfigError(
            f"tune.seeds and the test seeds share seed{'s' if len(shared) > 1 else ''} {', '.join(map(str, shared))}: a method "
            f"tuned on a seed it is then tested on is judged on its tuning noise; tuning seeds {seed_span(tuning_seeds)}, "
            f"test seeds {seed_span(test_seeds)}"
        )


def override(key: str, value) -> str:
    """A Hydra override that sets `key` to a trial's `value` exactly (floats in full: repr round-trips)."""
    return f"{key}={value!r}" if isinstance(value, float) else f"{key}={json.dumps(value) if isinstance(value, str) else value}"


def shown(key: str, value) -> str:
    """A trial's setting as people read it: floats to 3 significant figures (`agent.lr=0.00851`); `override` keeps
    the value whole, as the job and its params do."""
    return f"{key}={value:.3g}" if isinstance(value, float) else override(key, value)


def score(client: mlflow.MlflowClient, run_id: str, metric: str, objective: str) -> float:
    """One run's score, from its logged evaluation curve."""
    return curve_score(sorted((m.step, m.value) for m in client.get_metric_history(run_id, metric)), objective)


def curve_score(points: list[tuple[int, float]], objective: str) -> float:
    """An evaluation curve's score (its points in step order): its mean height over its steps (`auc`, trapezoids)
    or its last value; NaN for no points."""
    if not points:
        return math.nan
    if objective == "final" or len(points) == 1:
        return float(points[-1][1])
    area = sum((s1 - s0) * (v0 + v1) / 2 for (s0, v0), (s1, v1) in itertools.pairwise(points))
    return float(area / (points[-1][0] - points[0][0]))


def storage_url(config: DictConfig, tracking_uri: str) -> str:
    """Where the Optuna studies live: `tune.storage`, else a SQLite file beside a local SQLite MLflow store.
    A tracking server's database is MLflow's own (both keep an `alembic_version` table): Optuna gets its own."""
    if config.tune.storage:
        return str(config.tune.storage)
    if tracking_uri.startswith("sqlite:///"):
        return f"sqlite:///{Path(tracking_uri.removeprefix('sqlite:///')).parent / 'optuna.db'}"
    raise ConfigError(
        f"tune.storage is unset and the tracking store {tracking_uri} is not a local SQLite file: give the Optuna studies a "
        "database of their own, e.g. tune.storage=postgresql://user@host/optuna (trials then run on any machine of the team)"
    )


def trial_tags(trial: DictConfig | None) -> dict[str, str]:
    """A tuning trial's DQN run's link back to Optuna: its study's name and its trial's number (none outside a trial)."""
    return {} if trial is None else {STUDY_TAG: str(trial.study), TRIAL_TAG: str(trial.number)}


def open_study(name: str, storage: str) -> optuna.Study:
    """The arm's study `name` in `storage`, new or as a kill left it, with a TPE sampler seeded by the name and by how
    many trials the study has asked: the same command gives the same draws uninterrupted, and a resumed study never
    replays the start-up draws it already asked (a sampler seeded by the name alone would draw them again, and spend
    the arm's budget on repeats that then enter the TPE model and "best of N trials")."""
    study = optuna.create_study(study_name=name, storage=storage, direction="maximize", load_if_exists=True)
    asked = len(study.get_trials(deepcopy=False))
    seed = uuid.uuid5(uuid.NAMESPACE_OID, f"{name}:{asked}" if asked else name).int % 2**31  # a new study: as before
    study.sampler = optuna.samplers.TPESampler(seed=int(seed))
    return study


def ask_again_what_a_kill_cut_short(study: optuna.Study) -> list[int]:
    """The trials a kill left RUNNING, failed and asked again with their own settings (their jobs resume or are reused);
    their numbers."""
    cut = study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,))
    for trial in cut:
        study.enqueue_trial(trial.params)
        study.tell(trial.number, state=optuna.trial.TrialState.FAIL)
    return [t.number for t in cut]


def resumable(stored: dict, wanted: dict, name: str) -> None:
    """Refuse a stored study whose settings differ from this one's, naming what differs."""
    if not stored:
        return
    differing = sorted(k for k in stored.keys() | wanted.keys() if stored.get(k) != wanted.get(k))
    if differing:
        shown = "; ".join(f"{k}: {json.dumps(wanted.get(k))} here, {json.dumps(stored.get(k))} in the study" for k in differing)
        raise ConfigError(
            f"the tuning study {name} it would resume has other settings ({shown}): keep its settings to resume it, or start "
            "a new study with tune.name=<a new name>"
        )
