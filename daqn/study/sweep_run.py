"""The Hydra callback that gives a multirun its parent MLflow run: what the sweep compares, its
jobs' membership (daqn.tracking.sweep) and, when it ends, its report.

The report is a callback of its own (`report`, in conf/config.yaml: analysis.report.sweep_report), named
by its dotted path and imported when the sweep ends: the study never imports the analysis, and a job's
process never pays for its plotting libraries (about 1.2 s of each job's start-up).
"""

import atexit
import json
import logging
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NoReturn

import mlflow
from hydra.core.hydra_config import HydraConfig
from hydra.experimental.callback import Callback
from hydra.utils import get_method
from mlflow.entities import Param, RunTag
from mlflow.entities import Run as StoredRun
from mlflow.exceptions import MlflowException
from mlflow.utils.validation import MAX_PARAM_VAL_LENGTH
from omegaconf import DictConfig, OmegaConf

from daqn import signals, terminal
from daqn.errors import ConfigError
from daqn.study import naming, plan, record, tune
from daqn.study.naming import VERDICT_END
from daqn.tracking import claim, provenance, sweep, ui
from daqn.tracking.store import Store, StoreFault

log = logging.getLogger(__name__)

FAILED_JOB = "failed_job."  # tag prefix on a sweep's parent run: failed_job.<n> = "<its overrides> -> <its error>"

# `report` names a function report(client, parent run id, experiment name, output folder) -> the verdict's text
Report = Callable[[mlflow.MlflowClient, str, str, Path], str]


class SweepParentRun(Callback):
    """A failed job is recorded on the parent (tag `failed_job.<n>` with its overrides) while the
    other jobs go on; the parent ends FAILED if any job failed, FINISHED otherwise. `report` (a
    Report's dotted name) writes the sweep's analysis before the parent closes; a failing report is named on the parent
    (tag `report_error`) and in the log, and the parent still closes."""

    def __init__(self, report: str | None = None):
        self.report = report
        self.closing: tuple | None = None  # what _close takes, once the parent exists

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        """The sweep's parent run, before any job: its study checked, then the parent found (a study that grows, or
        the same sweep again after a kill) or created, then its heartbeat and its closing at the end."""
        try:  # before anything is stored; Hydra turns a callback's error into a warning: one line and the exit here
            checked = study_tags(config)
        except ConfigError as error:
            refuse(error)
        sweep_dir = Path(config.hydra.sweep.dir)
        sweep_dir.mkdir(parents=True, exist_ok=True)
        opened = Store.open(config.tracking)
        record.present_experiment(opened, config.tracking.experiment, config.env.headline_metric)
        swept, given = swept_and_given(config, checked)
        tags = parent_tags(config, sweep_dir, swept, given) | checked
        adopted = self.adopted(opened, config, given, tags)
        if adopted is None:
            run_id = self.created(opened, config, swept, given, sweep_dir, tags)
        else:
            run_id = readopt(opened.client, adopted, tags)
        # The parent is reported on and closed when the sweep ends, or, since Hydra skips on_multirun_end when a job
        # failed, at exit (where no thread pool takes work any more: MLflow downloads nothing there).
        heartbeat = claim.Heartbeat(opened.client, run_id).start()  # until the parent closes
        self.closing = (opened.client, run_id, config.tracking.experiment, sweep_dir / "analysis", self.report, heartbeat)
        atexit.register(self._close, *self.closing)
        log.info("MLflow parent run %s for sweep %s", run_id, sweep_dir)

    @staticmethod
    def adopted(opened: Store, config: DictConfig, given: dict[str, str], tags: dict[str, str]) -> StoredRun | None:
        """The parent this sweep continues: the study `study.extend` grows (its identity kept, `tags` then saying how
        it grew), or the same sweep's from an earlier launch; None for a new one. A parent whose sweep is still
        running elsewhere stops this one."""
        try:
            extended = extension(opened.client, config.study.extend, given) if config.study.extend else None
        except ConfigError as error:
            refuse(error)
        if extended is not None:
            tags.pop("sweep_key")
            grown = f"- **grown** {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}: `{tags['overrides']}`\n"
            tags[ui.DESCRIPTION] = extended.data.tags.get(ui.DESCRIPTION, "").rstrip("\n") + "\n" + grown
        adopted = extended or sweep.adoptable(opened.client, opened.experiment_id, tags["sweep_key"])
        if adopted is not None and claim.alive(adopted):
            print(
                f"error: the same sweep is running in process {claim.holder(adopted)} (MLflow parent run "
                f"{adopted.info.run_id}, launched as {adopted.data.tags.get('sweep_id')}): let it finish, or stop it and "
                "run this command again to continue it",
                file=sys.stderr,
                flush=True,
            )
            raise SystemExit(2)
        return adopted

    def created(
        self,
        opened: Store,
        config: DictConfig,
        swept: dict[str, str],
        given: dict[str, str],
        sweep_dir: Path,
        tags: dict[str, str],
    ) -> str:
        """A new parent run: its name, tags, the sweep's settings as params and the description it starts with."""
        client, experiment_id = opened.client, opened.experiment_id
        run_id = client.create_run(experiment_id, run_name=study_name(config, swept, sweep_dir), tags=tags).info.run_id
        params = [Param(k, v[:MAX_PARAM_VAL_LENGTH]) for k, v in given.items()]
        description = RunTag(ui.DESCRIPTION, self.description(config, swept, experiment_id, run_id))
        client.log_batch(run_id, params=params, tags=[description])
        return run_id

    def __getstate__(self) -> dict:
        """What a launcher sends its workers with each job's config: the parent's closing stays in this process."""
        return {"report": self.report, "closing": None}

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        if self.closing is not None:
            self._close(*self.closing)

    @staticmethod
    def description(config: DictConfig, swept: dict[str, str], experiment_id: str, run_id: str) -> str:
        members = ui.experiment_link(experiment_id, searchFilter=sweep.member_filter(run_id))
        fixed = " ".join(o for o in config.hydra.overrides.task if o.partition("=")[0] not in swept)
        opening = f"_The verdict is written here when the sweep ends._\n{VERDICT_END}\n\n"
        return (
            opening
            + f"A sweep on **{config.env.name}**.\n\n"
            + (
                ui.markdown_list(
                    {
                        "compared": ", ".join(f"`{k}` over {v}" for k, v in swept.items()) or "one configuration",
                        "fixed": f"`{fixed}`" if fixed else "the defaults",
                        "runs": f"[its jobs' DQN runs]({members}): those it ran, resumed or found finished and reused",
                        "analysis": "the verdict, the results table, learning curves and aggregates (`analysis/`) and "
                        "per-variant summary metrics, logged when the sweep ends; again with `python -m analysis.report "
                        f"--experiment {config.tracking.experiment} --parent {run_id} --out DIR`",
                    }
                )
            )
        )

    def on_job_end(self, config: DictConfig, job_return: Any, **kwargs: Any) -> None:
        if job_return.status.name != "FAILED":
            return
        # The public `return_value` re-raises the job's exception; `_return_value` holds it.
        error = f"{type(job_return._return_value).__name__}: {job_return._return_value}"
        try:
            opened = Store.open(config.tracking)
            parent = record.job_context(config, opened).parent
            if parent:
                opened.client.set_tag(
                    parent, f"{FAILED_JOB}{HydraConfig.get().job.num}", f"{' '.join(job_return.overrides)} -> {error}"[:5000]
                )
        except (MlflowException, OSError, StoreFault) as outage:  # the store is gone: the other jobs still run
            log.warning("could not record the failed job on its sweep's parent run (%s): %s", outage, error)

    @staticmethod
    def _close(
        client: mlflow.MlflowClient,
        run_id: str,
        experiment: str,
        out: Path,
        report: str | None = None,
        heartbeat: claim.Heartbeat | None = None,
    ) -> None:
        """The parent's report and status, at exit: a sweep stopped by Ctrl-C or SIGTERM ends KILLED
        with no verdict (its jobs did not all run), its description saying what finished."""
        if heartbeat is not None:
            heartbeat.stop()
        try:
            run = client.get_run(run_id)
            if run.info.status == "RUNNING":
                sweep.fold_jobs(client, run_id)
        except (MlflowException, OSError) as outage:
            log.warning("parent run %s left RUNNING: its store does not answer (%s)", run_id, outage)
            return
        if run.info.status != "RUNNING":
            return
        with signals.deferred(deliver=False):
            stop = signals.received()
            if stop is not None:
                _close_interrupted(client, run, stop)
                return
            SweepParentRun._report_and_end(client, run, experiment, out, report)

    @staticmethod
    def _report_and_end(client: mlflow.MlflowClient, run, experiment: str, out: Path, report: str | None) -> None:
        run_id = run.info.run_id
        if not ran_anything(client, run):  # stopped before its first job (a bad choice in its list): no study to show
            client.set_terminated(run_id, "FAILED")  # one restored from the trash is not RUNNING for ever
            client.delete_run(run_id)
            log.warning("no job of this sweep started: its parent run %s is deleted, not left FINISHED and empty", run_id)
            return
        if report is not None:
            try:
                written: Report = get_method(report)
                text = written(client, run_id, experiment, out)
                page = ui.where(ui.run_link(run.info.experiment_id, run_id), client.tracking_uri)
                where = f"The table, figures and this verdict: {out}/ and the sweep's parent run, {page}"
                print(f"\n{terminal.plain(text)}\n{where}\n", flush=True)
            except (
                SystemExit,
                Exception,
            ) as error:  # the report is a callback anyone may write: whatever it raises is named, and the parent closes
                log.error("no analysis for sweep parent run %s: %s", run_id, error)
                client.set_tag(run_id, "report_error", f"{type(error).__name__}: {error}"[:5000])
        failed = sorted((k.removeprefix(FAILED_JOB), v) for k, v in run.data.tags.items() if k.startswith(FAILED_JOB))
        if failed:  # above the verdict: it covers the other jobs only
            lines = "\n".join(
                f"- job #{job}: `{what.partition(' -> ')[0]}`: {what.partition(' -> ')[2].splitlines()[0]}"
                for job, what in failed
            )
            description = client.get_run(run_id).data.tags.get(ui.DESCRIPTION, "")
            note = f"**{len(failed)} job{'s' if len(failed) > 1 else ''} failed**; the verdict covers the others:\n{lines}\n\n"
            client.set_tag(run_id, ui.DESCRIPTION, note + description)
        client.set_terminated(run_id, "FAILED" if failed else "FINISHED")


def ran_anything(client: mlflow.MlflowClient, parent: StoredRun) -> bool:
    """Whether any job of the sweep got as far as a run or a recorded failure (a tuning study's runs included)."""
    if any(key.startswith(FAILED_JOB) for key in parent.data.tags):
        return True
    found = [sweep.member_filter(parent.info.run_id), f"tags.`mlflow.parentRunId` = '{parent.info.run_id}'"]
    return any(client.search_runs([parent.info.experiment_id], where, max_results=1) for where in found)


def study_name(config: DictConfig, swept: dict[str, str], sweep_dir: Path) -> str:
    """The parent run's name: the study's sweep file (`sweep-cartpole_paper`), else what an ad-hoc `-m`
    compares (`sweep-arm,semantics`), else its folder; a tuned study's says so (`tune-cartpole_paper`)."""
    named = OmegaConf.select(config, "hydra.runtime.choices.sweeps")
    compared = ",".join(sorted(k for k in swept if k != "seed"))
    kind = "tune" if tune.tuning(config) is not None else "sweep"
    return f"{kind}-{named or compared or sweep_dir.name}"


def refuse(error: ConfigError) -> NoReturn:
    print(f"error: {error}", file=sys.stderr, flush=True)
    raise SystemExit(2) from None


def study_tags(config: DictConfig) -> dict[str, str]:
    """What the sweep's report reads from its parent run: the effect its verdict names and a sequential
    study's design (its looks follow, one per batch); each value checked (ConfigError)."""
    tags = {}
    effect, level = plan.effect(config), plan.threshold(config)
    if effect is not None:
        tags[plan.EFFECT_TAG] = effect if isinstance(effect, str) else repr(effect)
    if level is not None:
        tags[plan.THRESHOLD_TAG] = repr(level)
    design = plan.sequential_design(config)
    if design is not None:
        tags[plan.SEQUENTIAL_TAG] = json.dumps({"design": design, "looks": [], "stopped": None})
    if tune.tuning(config) is not None and design is not None:
        raise ConfigError(
            "tune.trials and study.until=decided each choose the seeds: run the tuning first, then a sequential "
            "study of the tuned settings"
        )
    return tags


# What may differ between a study and the sweep that extends it: its seeds, how either is launched, read or recorded,
# and all else that is no part of a run's identity; but its tuning, which chose the settings its runs train with.
EXTENSIBLE = ("seed", "hydra.", "hydra/", *(section for section in naming.NOT_IDENTITY if section != "tune"))


def swept_and_given(config: DictConfig, checked: dict[str, str]) -> tuple[dict[str, str], dict[str, str]]:
    """The sweep's swept keys and every setting it was given, as the parent records them: a sequential study's
    sweeper draws the seeds, so its seeds say which, not the sweep file's list."""
    swept = naming.sweep_overrides(config)
    given = naming.sweep_overrides(config, swept_only=False)
    if plan.SEQUENTIAL_TAG in checked:
        design = json.loads(checked[plan.SEQUENTIAL_TAG])["design"]
        swept["seed"] = given["seed"] = f"range({design['max_seeds']}) in batches of {design['batch']}, until decided"
    return swept, given


def parent_tags(config: DictConfig, sweep_dir: Path, swept: dict[str, str], given: dict[str, str]) -> dict[str, str]:
    """The parent's tags: its sweep (folder, token, keys, overrides, identity), its source and its claimant."""
    tags = {
        "stage": "sweep",
        "sweep_id": str(sweep_dir),
        "sweep_token": config.launch.sweep,
        "swept_keys": json.dumps(sorted(swept)),
        "overrides": " ".join(config.hydra.overrides.task),
    } | provenance.source_tags()
    tags["sweep_key"] = sweep.sweep_key(given)
    return tags | claim.claimant() | claim.beat_now()


def readopt(client: mlflow.MlflowClient, adopted: StoredRun, tags: dict[str, str]) -> str:
    """The same sweep again (after a kill, say): its parent goes on, RUNNING, with this launch's tags and none of the
    last one's failures; its jobs resume or are reused."""
    run_id = adopted.info.run_id
    for key in adopted.data.tags:
        if key.startswith(FAILED_JOB):  # this launch records its own failures
            client.delete_tag(run_id, key)
    client.log_batch(run_id, tags=[RunTag(k, v) for k, v in tags.items()])
    client.update_run(run_id, status="RUNNING")
    sweep.forget_parent_runs()
    log.info("adopting MLflow parent run %s of the same sweep (launched before as %s)", run_id, adopted.data.tags.get("sweep_id"))
    return run_id


def extension(client: mlflow.MlflowClient, parent_id: str, given: dict[str, str]) -> StoredRun:
    """The sweep parent run `parent_id` that this sweep (given `given`) extends with more seeds; a
    ConfigError when it is no sweep's parent or ran another protocol (naming the setting that differs)."""
    try:
        parent = client.get_run(parent_id)
    except MlflowException:
        raise ConfigError(f"study.extend={parent_id}: no such MLflow run in this store") from None
    if parent.data.tags.get("stage") != "sweep":
        raise ConfigError(
            f"study.extend={parent_id}: that run is a {parent.data.tags.get('stage', 'non-sweep')} run, "
            "not a sweep's parent (its run name starts with sweep-)"
        )
    kept = {k: v[:MAX_PARAM_VAL_LENGTH] for k, v in given.items() if not k.startswith(EXTENSIBLE)}
    theirs = {k: v for k, v in parent.data.params.items() if not k.startswith(EXTENSIBLE)}
    differing = sorted(k for k in kept.keys() | theirs.keys() if kept.get(k) != theirs.get(k))
    if differing:
        shown = "; ".join(f"{k}: {kept.get(k, 'unset')} here, {theirs.get(k, 'unset')} in the study" for k in differing)
        raise ConfigError(f"study.extend={parent_id} ran another protocol, and only seeds may be added to it: {shown}")
    return parent


def _close_interrupted(client: mlflow.MlflowClient, parent: StoredRun, stop: str, wait_seconds: float = 15.0) -> None:
    """The parent of a sweep this process was told to stop (`stop`, a signal's name) ends KILLED: no
    verdict over part of its jobs. Its jobs' runs still RUNNING here end KILLED once their processes are
    gone (a worker killed with its pool never ends its own), as do a tuned study's tuning runs and their trials' runs;
    the description lists what finished and the closing line counts the trials that ended."""
    run_id, experiment_id = parent.info.run_id, parent.info.experiment_id
    deadline = time.monotonic() + wait_seconds
    _kill_members(client, experiment_id, run_id, stop, deadline)
    tunings = client.search_runs([experiment_id], f"tags.`mlflow.parentRunId` = '{run_id}' and tags.stage = 'tuning'")
    trials = set()
    for tuning in tunings:
        ended = _kill_members(client, experiment_id, tuning.info.run_id, stop, deadline)
        trials |= {
            (tuning.info.run_id, m.data.tags.get(tune.TRIAL_TAG))
            for m in ended
            if m.info.status == "FINISHED" or "pruned" in m.data.tags
        }
        if tuning.info.status == "RUNNING":
            client.set_terminated(tuning.info.run_id, "KILLED")
    finished = sorted(
        f"{m.data.tags.get(sweep.variant_tag(run_id), m.data.tags.get('variant', '?'))} seed {m.data.tags.get('seed', '?')}"
        for m in client.search_runs([experiment_id], sweep.member_filter(run_id))
        if m.info.status == "FINISHED"
    )
    note = (
        f"_Stopped ({stop}) before all its jobs ran: no verdict. Finished: {', '.join(finished) or 'none'}. "
        "Run the same command again to continue it (finished jobs are reused)._\n"
    )
    description = parent.data.tags.get(ui.DESCRIPTION, "")
    opening = description.partition(VERDICT_END)
    client.set_tag(run_id, ui.DESCRIPTION, note + VERDICT_END + opening[2] if opening[1] else note + description)
    client.set_terminated(run_id, "KILLED")
    tuned = f"; tuning trials that ended (finished or pruned): {len(trials)}" if tunings else ""
    log.warning("sweep parent run %s ends KILLED (%s): finished so far: %s%s", run_id, stop, ", ".join(finished) or "none", tuned)


def _kill_members(client: mlflow.MlflowClient, experiment_id: str, run_id: str, stop: str, deadline: float) -> list[StoredRun]:
    """The member runs of `run_id`, each still RUNNING ended KILLED once its process is gone (waiting until `deadline`
    for one that is ending its own run); every member as it is then."""
    members = []
    for member in client.search_runs([experiment_id], sweep.member_filter(run_id)):
        while member.info.status == "RUNNING" and claim.alive(member) and time.monotonic() < deadline:
            time.sleep(0.5)
            member = client.get_run(member.info.run_id)
        if member.info.status == "RUNNING" and not claim.alive(member):
            client.set_tag(member.info.run_id, "stopped_with_sweep", stop)
            client.set_terminated(member.info.run_id, "KILLED")
            member = client.get_run(member.info.run_id)
        members.append(member)
    return members
