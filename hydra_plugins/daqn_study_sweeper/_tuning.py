"""A tuning study as a sweep (`tune.trials=N`): each arm gets N Optuna trials (ask and tell, TPE) on the
tuning seeds, each trial's jobs going through the configured launcher like any sweep's; then every arm
runs at its own best configuration on the sweep's seeds (and, with `tune.untuned`, at the defaults too).

Optuna's studies live in an RDB storage (daqn.study.tune.storage_url), one per arm, named after what
the sweep tunes (tune.study_key) and `tune.name`: the same command after a kill loads its studies,
counts the trials that ended and asks again the ones a kill left running, whose jobs then resume or
are reused through the run identity like any job's; the same study with more test seeds reuses its
tuning, and one with another budget, space or objective is refused.

Each arm's trials are the members of its own tuning parent run, a child of the sweep's parent, which
ends with the best configuration, the trial history and Optuna's plots; the sweep's parent holds the
test runs, and its verdict says how they were tuned (analysis/report.py).
"""

import json
import logging
import math
import sys
import tempfile
import uuid
import warnings
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # the plots are files; the sweeping process may have no display
import matplotlib.pyplot as plt
import optuna
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.utils import JobReturn, JobStatus
from mlflow.entities import Param
from mlflow.utils.validation import MAX_PARAM_VAL_LENGTH
from omegaconf import DictConfig, OmegaConf
from optuna.visualization import matplotlib as plots

from daqn.errors import ConfigError
from daqn.study import naming, tune
from daqn.study.tune import Tuning
from daqn.tracking import sweep, ui
from daqn.tracking.store import Store
from hydra_plugins.daqn_study_sweeper._callables import Check

log = logging.getLogger(__name__)

ENDED = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.FAIL, optuna.trial.TrialState.PRUNED)
FAILED_ATTR = "failed_runs"  # on a trial that ended FAIL because a run failed (not one a kill left running)
RUNS_ATTR = "mlflow_runs"  # on every trial whose jobs ended: the ids of its MLflow runs


def cause(result: JobReturn) -> str:
    """A failed job's error in one line (the public `return_value` re-raises it; `_return_value` holds it)."""
    error = result._return_value
    return f"{type(error).__name__}: {str(error).splitlines()[0] if str(error) else ''}"


class Arm:
    """One arm of the study (its jobs' `overrides`; `label`, what sets it apart, e.g. "arm=dqn"): its Optuna
    study and its tuning parent run."""

    def __init__(
        self, overrides: list[str], label: str, space: tuple[tune.Dimension, ...], study: optuna.Study, parent: str, token: str
    ):
        self.overrides, self.label, self.space = overrides, label, space
        self.study, self.parent, self.token = study, parent, token

    def ended(self) -> int:
        """Trials that count against the budget: those that ended, less the ones a kill cut short (asked again)."""
        return sum(
            1
            for t in self.study.get_trials(deepcopy=False, states=ENDED)
            if t.state != optuna.trial.TrialState.FAIL or FAILED_ATTR in t.user_attrs
        )

    def jobs(self, trial: optuna.trial.Trial, seeds: Sequence[int]) -> list[list[str]]:
        """The trial's jobs, one per tuning seed, alike but for `seed=`: `launch.seeds_per_process` trains them as one
        lockstep group (_grouping). Each finds its place among the trial's seeds, and the trial it reports to (its
        pruner), in `tune.trial`."""
        values = [tune.override(key, value) for key, value in trial.params.items()]
        which = f"study:{json.dumps(self.study.study_name)},number:{trial.number},seeds:[{','.join(map(str, seeds))}]"
        return [
            [f"seed={seed}", *self.overrides, *values, f"launch.sweep={self.token}", f"tune.trial={{{which}}}"] for seed in seeds
        ]


class TuningStudy:
    def __init__(self, sweeper, tuning: Tuning, arguments: list[str], check: Check):
        optuna.logging.set_verbosity(optuna.logging.WARNING)  # each trial gets one line of ours instead
        self.sweeper, self.tuning, self.check = sweeper, tuning, check
        self.config: DictConfig = sweeper.config
        self.loader = sweeper.hydra_context.config_loader
        parser = OverridesParser.create(config_loader=self.loader)
        params = [f"{k}={v}" for k, v in sweeper.params.items()]
        latest = {o.key_or_group: o for o in parser.parse_overrides(params + list(arguments))}  # the command line wins
        seeds = latest.pop("seed", None)
        if seeds is None:
            raise ConfigError(
                "a tuned study tests every arm on the sweep's seeds, which the tuning never sees: give them, e.g. seed=range(20)"
            )
        self.test_seeds = [int(s[0].partition("=")[2]) for s in sweeper.split_arguments([seeds], None)[0]]
        tune.check_seeds(tuning.seeds, self.test_seeds)
        self.arm_overrides = sweeper.split_arguments(list(latest.values()), None)[0]
        self.swept = {key for key, o in latest.items() if o.is_sweep_override()}  # what tells the arms apart
        self.opened = Store.open(self.config.tracking)
        parent = sweep.parent_run(self.opened.uri, self.config.launch.sweep)
        if parent is None:
            raise ConfigError("a tuning study records its arms on its sweep's parent run, and none was found")
        self.parent = parent
        self.storage = tune.storage_url(self.config, self.opened.uri)
        self.key = tune.study_key(naming.sweep_overrides(self.config, swept_only=False))
        self.returns: list[Sequence[JobReturn]] = []

    def run(self) -> list[Sequence[JobReturn]]:
        arms = [self._arm(overrides) for overrides in self.arm_overrides]
        for arm in arms:  # every value a trial may take is one its jobs accept, before any trial runs
            self._check_space(arm)
        for arm in arms:
            self._ask_again_what_a_kill_cut_short(arm)
        while any(arm.ended() < self.tuning.trials for arm in arms):
            self._round(arms)
        best = {arm.label: self._close_tuning(arm) for arm in arms}
        untuned = self._child("all", "untuned", "every arm at the defaults on the test seeds") if self.tuning.untuned else None
        record = self.tuning.settings() | {
            "test_seeds": self.test_seeds,
            "best": {k: v[0] for k, v in best.items()},
            "values": {k: v[1] for k, v in best.items()},
            "untuned": untuned[0] if untuned else None,
        }
        self.opened.client.set_tag(self.parent, tune.TAG, json.dumps(record))
        batch = []
        for seed in self.test_seeds:  # outermost: a test stopped early still has whole seeds of every arm
            for arm in arms:
                values = [tune.override(k, v) for k, v in best[arm.label][0].items()]
                batch.append([f"seed={seed}", *arm.overrides, *values, "tune.tested=true"])
                if untuned:
                    batch.append([f"seed={seed}", *arm.overrides, f"launch.sweep={untuned[1]}"])
        log.info("tuning done: every arm at its best on test seeds %s (%d jobs)", tune.seed_span(self.test_seeds), len(batch))
        results = self._launch(batch)
        failed = [r for r in results if r.status != JobStatus.COMPLETED]
        if untuned:
            self.opened.client.set_terminated(untuned[0], "FAILED" if failed else "FINISHED")
        for result in failed:  # one line each; the verdict covers the others
            print(f"error: a test job ({' '.join(result.overrides or [])}) failed: {cause(result)}", file=sys.stderr, flush=True)
        if failed:
            raise SystemExit(1)
        return self.returns

    def _launch(self, batch: list[list[str]]) -> Sequence[JobReturn]:
        self.sweeper.validate_batch_is_legal(batch)
        results = self.sweeper.launcher.launch(batch, initial_job_idx=sum(len(r) for r in self.returns))
        self.returns.append(results)
        return results

    def _arm(self, overrides: list[str]) -> Arm:
        composed = self.loader.load_sweep_config(self.config, [*overrides, "seed=0"])
        space = self.tuning.space_for(composed.pretrain.corpus != "none")
        label = self.label(overrides)
        name = self.study_name(composed, label)
        study = tune.open_study(name, self.storage)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            seeds = tune.seed_span(self.tuning.seeds)
            study.set_metric_names([f"{self.tuning.objective} of {self.tuning.metric} over seeds {seeds}"])
        study.set_user_attr("arm", label)  # what the study's name says in words, for a reader of the storage
        settings = self.tuning.settings() | {"space": {d.key: d.as_json() for d in space}}
        tune.resumable(study.user_attrs.get("settings", {}), settings, name)
        study.set_user_attr("settings", settings)
        parent, token = self._child(
            label, "trials", f"{self.tuning.trials} trials over {', '.join(d.key for d in space)}", swept=[d.key for d in space]
        )
        return Arm(overrides, label, space, study, parent, token)

    def study_name(self, composed: DictConfig, label: str) -> str:
        """The arm's Optuna study, named in words (the sweep, the arm, the env and its steps, `tune.name`) and by the
        key of what it tunes: the same command finds it again. A study begun under the older name keeps it."""
        sweep_file = OmegaConf.select(self.config, "hydra.runtime.choices.sweeps") or "sweep"
        name = f"{sweep_file} {label}: {composed.env.id}, {composed.train.steps:,} steps ({self.tuning.name}, {self.key})"
        legacy = f"{self.tuning.name}:{self.config.tracking.experiment}:{self.key}:{label}"
        return legacy if legacy in optuna.get_all_study_names(self.storage) else name

    def label(self, overrides: list[str]) -> str:
        """What sets the arm apart (`arm=dqn`): the swept values, else the method's own keys as given."""
        keys = self.swept or naming.METHOD_KEYS
        return " ".join(o for o in overrides if o.partition("=")[0].lstrip("+~") in keys) or "default"

    def _child(self, label: str, role: str, what: str, swept: list[str] | None = None) -> tuple[str, str]:
        """A child of the sweep's parent whose token the jobs of `role` (of arm `label`) carry (found again after a kill)."""
        client = self.opened.client
        found = client.search_runs(
            [self.opened.experiment_id],
            f"tags.`mlflow.parentRunId` = '{self.parent}' and tags.`{tune.ARM_TAG}` = '{label}' "
            f"and tags.`{tune.ROLE_TAG}` = '{role}'",
        )
        if found:
            client.update_run(found[0].info.run_id, status="RUNNING")
            return found[0].info.run_id, found[0].data.tags["sweep_token"]
        token = uuid.uuid4().hex
        tags = {
            "stage": "tuning",
            "sweep_token": token,
            "swept_keys": json.dumps(["seed", *(swept or [])]),
            "mlflow.parentRunId": self.parent,
            tune.ARM_TAG: label,
            tune.ROLE_TAG: role,
        }
        run = client.create_run(self.opened.experiment_id, run_name=f"{role}-{label.replace(' ', '-')}", tags=tags)
        members = ui.experiment_link(self.opened.experiment_id, searchFilter=sweep.member_filter(run.info.run_id))
        description = f"The {role} of `{label}` in the tuned study {self.parent}: {what}. [Its runs]({members})."
        client.set_tag(run.info.run_id, ui.DESCRIPTION, description)
        return run.info.run_id, token

    def _job_config(self, overrides: list[str]) -> DictConfig:
        """What a job of `overrides` composes to, less Hydra's own node (its job fields exist only in a job)."""
        composed = self.loader.load_sweep_config(self.config, [*overrides, "seed=0"])
        return OmegaConf.masked_copy(composed, [k for k in composed if k != "hydra"])

    def _check_space(self, arm: Arm) -> None:
        reference = self._job_config(arm.overrides)
        for dimension in arm.space:
            for value in dimension.ends():
                job = self._job_config([*arm.overrides, tune.override(dimension.key, value)])
                try:
                    self.check(job, reference)
                except ConfigError as error:
                    who = f"a job of {arm.label}"
                    raise ConfigError(f"tune.space.{dimension.key} reaches {value!r}, which {who} refuses: {error}") from None

    def _ask_again_what_a_kill_cut_short(self, arm: Arm) -> None:
        cut = tune.ask_again_what_a_kill_cut_short(arm.study)
        if cut:
            log.info(
                "tuning %s: %d trial(s) a kill cut short asked again: %s",
                arm.label,
                len(cut),
                ", ".join(f"#{number}" for number in cut),
            )

    def _round(self, arms: list[Arm]) -> None:
        asked: list[tuple[Arm, optuna.trial.Trial, slice]] = []
        batch: list[list[str]] = []
        for arm in arms:
            for _ in range(min(self.tuning.per_round, self.tuning.trials - arm.ended())):
                trial = arm.study.ask({d.key: d.distribution() for d in arm.space})
                jobs = arm.jobs(trial, self.tuning.seeds)
                asked.append((arm, trial, slice(len(batch), len(batch) + len(jobs))))
                batch += jobs
        results = self._launch(batch)
        client = self.opened.client
        for arm, trial, where in asked:
            ran = results[where]
            failed = [r for r in ran if r.status != JobStatus.COMPLETED]
            runs = [r.return_value["run_id"] for r in ran if r.status == JobStatus.COMPLETED]
            trial.set_user_attr(RUNS_ATTR, runs)  # the trial's MLflow runs, one per tuning seed
            scores = (
                []
                if failed
                else [tune.score(client, r.return_value["run_id"], self.tuning.metric, self.tuning.objective) for r in ran]
            )
            if failed or not all(math.isfinite(s) for s in scores):
                why = "; ".join(cause(r)[:300] for r in failed) or "no score"
                trial.set_user_attr(FAILED_ATTR, why)
                arm.study.tell(trial, state=optuna.trial.TrialState.FAIL)
                log.warning("tuning %s: trial #%d failed (%s): %s", arm.label, trial.number, self._progress(arm), why)
                continue
            pruned = [r.return_value["pruned"] for r in ran if r.return_value.get("pruned")]
            if pruned:  # never a result: its runs ended KILLED
                arm.study.tell(trial, state=optuna.trial.TrialState.PRUNED)
                log.info("tuning %s: trial #%d pruned (%s): %s", arm.label, trial.number, self._progress(arm), pruned[0])
                continue
            value = sum(scores) / len(scores)
            arm.study.tell(trial, value)
            shown = ", ".join(tune.shown(k, v) for k, v in trial.params.items())
            log.info(
                "tuning %s: trial #%d (%s): %s -> %s %.4g (best %.4g)",
                arm.label,
                trial.number,
                self._progress(arm),
                shown,
                self.tuning.objective,
                value,
                arm.study.best_value,
            )

    def _progress(self, arm: Arm) -> str:
        """How far the arm's budget is spent (Optuna numbers trials from 0, and a trial a kill cut short takes a number)."""
        return f"{arm.ended()} of {self.tuning.trials} ended"

    def _close_tuning(self, arm: Arm) -> tuple[dict, float]:
        """The arm's best configuration and score, logged on its tuning parent with the history and plots."""
        client = self.opened.client
        complete = arm.study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))
        if not complete:
            client.set_terminated(arm.parent, "FAILED")
            raise ConfigError(
                f"tuning {arm.label}: none of its {self.tuning.trials} trials finished; their errors are on the "
                f"tuning run {arm.parent} (trials.csv) and in the log"
            )
        best = arm.study.best_trial
        params = [Param(f"best.{k}", str(v)[:MAX_PARAM_VAL_LENGTH]) for k, v in best.params.items()]
        logged = client.get_run(arm.parent).data.params
        client.log_batch(arm.parent, params=[p for p in params if p.key not in logged])
        value = float(arm.study.best_value)
        client.log_metric(arm.parent, f"tune/best_{self.tuning.objective}", value)
        with tempfile.TemporaryDirectory() as folder:
            out = Path(folder)
            trials = arm.study.trials_dataframe()
            for column in [c for c in trials if c.startswith("params_") and trials[c].dtype.kind == "f"]:
                trials[column] = trials[column].map(lambda v: float(f"{v:.3g}"))  # as read; the full value is each run's param
            trials.to_csv(out / "trials.csv", index=False)
            chosen = {"params": best.params, "value": value, "trial": best.number}
            (out / "best.json").write_text(json.dumps(chosen, indent=1))
            self._plot(arm.study, out)
            for path in sorted(out.iterdir()):
                client.log_artifact(arm.parent, str(path), "tuning")
        client.set_terminated(arm.parent, "FINISHED")
        log.info(
            "tuning %s: best of %d trials: %s (%s %.4g)",
            arm.label,
            self.tuning.trials,
            ", ".join(tune.shown(k, v) for k, v in best.params.items()),
            self.tuning.objective,
            value,
        )
        return best.params, value

    @staticmethod
    def _plot(study: optuna.Study, out: Path) -> None:
        complete = study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)  # stable since Optuna 2.2, still so labelled
            plots.plot_optimization_history(study)
            plt.savefig(out / "optimization_history.png", dpi=120, bbox_inches="tight")
            plt.close("all")
            if len(complete) >= 2:  # importances compare finished trials
                plots.plot_param_importances(study)
                plt.savefig(out / "param_importances.png", dpi=120, bbox_inches="tight")
                plt.close("all")
