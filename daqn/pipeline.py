"""One DAQN job, top to bottom (`run_job`):

    plan       the config resolved once: env plug-in, corpus, names, identity
    (a finished run of the same config is reported, not run again)
    build      the game, the Q-network every method of a seed starts from, the transfer
    pretrain   corpus -> auto-encoder (or one reused) -> its encoder copied into the Q-network
    open       the DQN run (a new one, its inputs recorded; or the crashed one continued from its checkpoint)
    train      DQN, evaluated and checkpointed as it goes
    finish     the trained policy, its files and model, the stage times; the summary printed

Names: `plugin` is the env's plug-in (daqn.envs.plugin), `game` the gymnasium env it makes, and
`cfg.env` the config section; a `job` is one command's work (one point of a sweep), `run` always
an MLflow run.
"""

import contextlib
import dataclasses
import logging
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import gymnasium as gym
import numpy as np
import psutil
import torch
from hydra.core.hydra_config import HydraConfig
from mlflow.entities import Run as StoredRun
from mlflow.entities import RunStatus
from mlflow.exceptions import MlflowException
from omegaconf import DictConfig, ListConfig, OmegaConf
from sqlalchemy.exc import SQLAlchemyError

from daqn import envs, machine, precision, pretraining, resume, semantics, stopwatch, torchfile, validation, video
from daqn.corpora import Corpus
from daqn.data import datasets
from daqn.data.contact_sheet import save_png
from daqn.dqn import loop
from daqn.dqn import replay as replays
from daqn.dqn.state import Schedule, TrainState, init_state
from daqn.envs.plugin import EnvPlugin
from daqn.errors import ConfigError, SeedsFailed, StoreFault
from daqn.evaluate import Evaluator
from daqn.nets import EncoderModel, QNetwork, initialise
from daqn.objectives import Objective
from daqn.policy import mlflow_model
from daqn.policy.baselines import UniformQ
from daqn.policy.files import save_policy
from daqn.study import naming, pruning, record, tune
from daqn.study.naming import Method, Names
from daqn.tracking import claim, provenance, runs, store, sweep, ui
from daqn.tracking.store import Store
from daqn.transfer import Transfer

log = logging.getLogger(__name__)
POOL = 256  # corpus observations a pretraining picture's nearest neighbours are drawn from


@dataclasses.dataclass(frozen=True)
class Job:
    """One job's config resolved once into what its stages use."""

    cfg: DictConfig
    plugin: EnvPlugin
    corpus: Corpus
    objective: Objective  # how the encoder learns from the corpus (unused without one)
    method: Method  # what it pretrains on, how, and how much of the encoder it takes (study.naming)
    store: Store  # where its runs go, opened once
    context: sweep.JobContext  # its sweep (folder, parent run, swept keys); empty outside one
    names: Names
    data: dict  # what it reads beyond its config (resume.data_fingerprint): part of its identity
    key: str  # its identity (resume.run_key): how the same command finds this run again
    out: Path  # its folder: files before they are logged, the journal if the store stops answering
    device: torch.device
    grouped: bool = False  # one seed of a lockstep group (launch.group): its overrides are its own job's

    def own(self) -> contextlib.AbstractContextManager:
        """While this job plans or records its runs: a group's seed names its own overrides (provenance.replicate)."""
        return provenance.replicate(self.cfg.seed) if self.grouped else contextlib.nullcontext()


def _output_dir() -> Path:
    if HydraConfig.initialized():
        return Path(HydraConfig.get().runtime.output_dir)
    return Path(tempfile.mkdtemp(prefix="daqn-"))


def _method(cfg: DictConfig, corpus: Corpus, objective: Objective) -> Method:
    return Method.of(corpus.pretrains, corpus.name, None if objective.is_default else objective.name, cfg.transfer)


def method_of(cfg: DictConfig) -> Method:
    """The method a config trains, as its job names and tags it (the README's methods table is tested with it)."""
    _, corpus, objective = validation.validate(cfg)
    return _method(cfg, corpus, objective)


def plan(cfg: DictConfig, out: Path, grouped: bool = False) -> Job:
    """The job of config `cfg` (a lockstep group's seed with `grouped`, run inside provenance.replicate of its seed)."""
    plugin, corpus, objective = validation.validate(cfg)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    opened = Store.open(cfg.tracking)
    context = record.job_context(cfg, opened)
    method = _method(cfg, corpus, objective)
    trial = None if cfg.tune.trial is None else int(cfg.tune.trial.number)
    names = Names.of(method, cfg.seed, context.swept, provenance.hydra_overrides(), trial, naming.game_of(cfg.env))
    data = resume.data_fingerprint(plugin, corpus)
    key = resume.run_key(cfg, data)
    return Job(cfg, plugin, corpus, objective, method, opened, context, names, data, key, out, torch.device(cfg.device), grouped)


def initial_qnetwork(network: DictConfig, init: str, seed: int, game: gym.Env) -> QNetwork:
    """The Q-network before any transfer: the same for every method of a seed, so comparisons are paired."""
    torch.manual_seed(seed)
    qnet = QNetwork(network, game.observation_space.shape, game.action_space.n)  # type: ignore[arg-type, attr-defined]
    return initialise(qnet, init)


def build(job: Job) -> tuple[gym.Env, QNetwork, Transfer]:
    """The game, the initial Q-network and the transfer resolved against it; a replay memory that
    cannot fit, a bad depth or a network the auto-encoder cannot mirror is refused before any work."""
    cfg = job.cfg
    game = job.plugin.make()
    space = game.observation_space
    assert space.shape is not None and space.dtype is not None
    replays.check_fits(cfg.agent.memory, space.shape, space.dtype, job.plugin.frame_stack(), psutil.virtual_memory().available)
    qnet = precision.prepare(initial_qnetwork(cfg.env.network, cfg.semantics.init, cfg.seed, game).to(job.device), cfg.precision)
    if slow := precision.warning(cfg.precision, job.device, qnet):
        log.warning(slow)
    transfer = Transfer.of(cfg.transfer, qnet.encoder)
    if job.method.pretrains:
        job.objective.build(cfg.env.network, qnet.obs_shape)  # one whose head cannot be built on this encoder
    return game, qnet, transfer


def pretrain(jobs: Sequence[tuple[Job, QNetwork, Transfer]]) -> dict[int, tuple[dict[str, str], datasets.Record]]:
    """The encoders of new runs that pretrain, by seed: each job's auto-encoder reused or, claimed, fitted (K > 1
    together where they can be: _fit) in its own pretraining run, and copied into its Q-network. Lineage tags for
    each DQN run and its corpus's data set record.

    An auto-encoder with exactly the same corpus, network, settings and seed is found through
    MLflow (tag `ae_key`) and reused, so sweeps on one tracking server train each one once; a job
    that needs one another job is training waits for it (daqn.tracking.claim).
    """
    claims: dict[int, Claim] = {}
    for job, qnet, _ in jobs:
        with job.own():
            claims[job.cfg.seed] = _claim_pretraining(job, qnet.obs_shape)
    fitting = [(job, claims[job.cfg.seed]) for job, _, _ in jobs if claims[job.cfg.seed].run is not None]
    try:
        fitted = _fit(fitting)
    except Exception as error:  # their runs ended FAILED
        if len(fitting) < 2:
            raise
        log.warning("pretraining seeds %s together failed (%s); each pretrains alone", [j.cfg.seed for j, _ in fitting], error)
        fitted, shapes = {}, {job.cfg.seed: qnet.obs_shape for job, qnet, _ in jobs}
        for job, _ in fitting:  # in a new run each: one that fails again fails its job, saying why
            with job.own():
                claims[job.cfg.seed] = again = _claim_pretraining(job, shapes[job.cfg.seed])
            fitted |= _fit([(job, again)]) if again.run is not None else {}
    pretrained = {}
    for job, qnet, transfer in jobs:
        key, corpus_data, reused, run = claims[job.cfg.seed]
        if reused:
            weights = job.store.download(reused, "autoencoder.pt", job.out)
            ae = pretraining.load(job.objective, job.cfg.env.network, qnet.obs_shape, weights, job.device)
            log.info("reusing auto-encoder of MLflow run %s (ae_key %s)", reused, key)
        else:
            ae, corpus_data = fitted[job.cfg.seed]
        copied = transfer.copy(ae.encoder, qnet.encoder)
        lineage = {
            "pretrain_run_id": reused or run.id,  # type: ignore[union-attr]
            "pretrain_reused": str(bool(reused)).lower(),
            "transferred_layers": ",".join(copied),
        }
        pretrained[job.cfg.seed] = lineage, dataclasses.replace(corpus_data, context="pretraining")
    return pretrained


class Claim(NamedTuple):
    """A job's auto-encoder: its key and corpus record, and either a finished run of it to reuse (its id) or a new
    pretraining run this job owns (claimed, so that other jobs wait for it: autoencoder.reuse)."""

    key: str
    corpus: datasets.Record
    reused: str | None
    run: runs.Run | None


def _claim_pretraining(job: Job, obs_shape: tuple) -> Claim:
    cfg, corpus = job.cfg, job.corpus
    fingerprint = corpus.fingerprint(job.plugin)
    key = pretraining.cache_key(cfg, fingerprint)
    corpus_data = datasets.Record(
        f"{cfg.env.name}-{corpus.name}", pretraining.corpus_key(cfg, fingerprint), corpus.source(job.plugin)
    )

    def start() -> runs.Run:
        tags = {"ae_key": key, "objective": job.objective.name} | claim.claimant()
        run = record.start(cfg, job.store, job.context, "autoencoder", f"{_pretraining_name(job)}-seed{cfg.seed}", tags, job.out)
        shows = job.objective.shows() if len(obs_shape) == 3 else None  # vector observations get no picture
        record.describe(
            run, job.context, record.pretraining_notes(run, cfg, job.objective.name, job.corpus.name, key, corpus_data, shows)
        )
        return run

    if cfg.autoencoder.reuse:
        wanted = {"stage": "autoencoder", "ae_key": key}
        reused, run = claim.finished_or_claimed(job.store, wanted, start, cfg.autoencoder.wait_minutes, "auto-encoder")
        return Claim(key, corpus_data, reused, run)
    return Claim(key, corpus_data, None, start())


def _pretraining_name(job: Job) -> str:
    """`ae-all` for the paper's auto-encoder, `vae-all` (the objective's name) for another."""
    return f"{job.objective.name}-{job.corpus.name}"


def _fit(claimed: Sequence[tuple[Job, Claim]]) -> dict[int, tuple[EncoderModel, datasets.Record]]:
    """The claimed auto-encoders fitted, each in its own pretraining run (its corpus, params, loss curves, weights and
    a picture of what it learnt), K > 1 of them as one where they can be (pretraining.fit_seeds). By seed, with each
    one's corpus record."""
    if not claimed:
        return {}
    first, seeds = claimed[0][0], [job.cfg.seed for job, _ in claimed]
    cfg, runs_of = first.cfg, [run for _, (_, _, _, run) in claimed if run is not None]
    assert len(runs_of) == len(claimed), "only claimed auto-encoders are fitted"
    with contextlib.ExitStack() as every:  # a failure ends every one of these runs FAILED
        inputs = []
        for (job, own), run in zip(claimed, runs_of, strict=True):
            every.enter_context(run)
            every.enter_context(claim.Heartbeat(run.client, run.id))
            with job.own():
                inputs.append(_pretraining_inputs(job, run, own.corpus))
        with stopwatch.stage("auto-encoder"):
            models = pretraining.fit_seeds(
                first.objective,
                cfg.env.network,
                [observations for observations, _ in inputs],
                cfg.autoencoder,
                seeds,
                first.device,
                [run.log_metrics for run in runs_of],
                cfg.semantics.init,
                first.corpus.stride(first.plugin),
                cfg.precision,
            )
        for (job, _), run, ae, (observations, _) in zip(claimed, runs_of, models, inputs, strict=True):
            _publish_pretrained(job, run, ae, observations)
    return {job.cfg.seed: (ae, corpus_data) for (job, _), ae, (_, corpus_data) in zip(claimed, models, inputs, strict=True)}


def _pretraining_inputs(job: Job, run: runs.Run, corpus_data: datasets.Record) -> tuple[np.ndarray, datasets.Record]:
    """The corpus collected for this seed, logged with the pretraining run's params; its record, profiled."""
    cfg = job.cfg
    with stopwatch.stage("data"):
        observations = job.corpus.observations(job.plugin, cfg.seed)
    profile = {"samples": len(observations), "shape": list(observations.shape[1:])}
    corpus_data = dataclasses.replace(corpus_data, profile=profile)
    run.log_inputs([corpus_data])
    run.log_params(runs.flatten(OmegaConf.masked_copy(cfg, ["env", "pretrain", "autoencoder", "seed"])))
    return observations, corpus_data


def _publish_pretrained(job: Job, run: runs.Run, ae: EncoderModel, observations: np.ndarray) -> None:
    """The pretrained weights and the picture of what they learnt, in the pretraining run."""
    torchfile.save(ae.state_dict(), job.out / "autoencoder.pt", "auto-encoder")
    run.log_artifact(job.out / "autoencoder.pt")
    shown = job.plugin.reconstruction_inputs(observations)
    if shown is not None:
        grid = pretraining.picture(job.objective, ae, shown, observations[:POOL], job.device)
        run.log_artifact(save_png(grid, job.out / f"{job.objective.shows()}.png"))


def open_new_run(job: Job, pretrained: tuple[dict[str, str], datasets.Record] | None) -> tuple[runs.Run, list[datasets.Record]]:
    """The DQN run with its lineage (`pretrained`: the lineage tags and corpus record of its encoder, where the
    method pretrains), identity and description; the data sets it reads."""
    cfg = job.cfg
    data = job.plugin.data_sets()
    lineage: dict[str, str] = {}
    if pretrained is not None:
        lineage, corpus_data = pretrained
        data.append(corpus_data)
    tags = lineage | {
        "objective": job.objective.name if job.method.pretrains else "none",
        "semantics": semantics.label(cfg.semantics),
        "run_key": job.key,
        "protocol": resume.protocol_key(cfg, job.data),
        "job_folder": str(job.out),  # where a verified copy of its checkpoint is, should the store's be damaged
        **claim.claimant(),  # this process writes it (daqn.tracking.claim)
        **machine.tags(job.device),  # the same seed takes another path on another CPU
        **tune.trial_tags(cfg.tune.trial),  # a tuning trial's job: its Optuna study and trial
    }
    run = record.start(cfg, job.store, job.context, "dqn", job.names.run, tags | job.method.tags(), job.out, job.names)
    record.describe(run, job.context, record.dqn_notes(run, cfg, job.method, job.names, lineage, data, tags["protocol"]))
    return run, data


def record_inputs(job: Job, run: runs.Run, data: list[datasets.Record]) -> None:
    """A new run's params, resolved config and overrides, data sets, and the files that show what the agent sees."""
    cfg = job.cfg
    overrides = provenance.hydra_overrides()
    run.log_params(record.in_reading_order(runs.flatten(cfg) | {"overrides": " ".join(overrides)}))
    (job.out / "config.yaml").write_text(OmegaConf.to_yaml(cfg, resolve=True))
    (job.out / "overrides.yaml").write_text(OmegaConf.to_yaml(overrides))
    run.log_artifact(job.out / "config.yaml")
    run.log_artifact(job.out / "overrides.yaml")
    if data:
        run.log_inputs(data)
    for path in job.plugin.artifacts(job.out):
        run.log_artifact(path)


def reopen_run(job: Job, previous_id: str, qnet: QNetwork, transfer: Transfer) -> runs.Run:
    """The crashed run, RUNNING again; the checkpoint holds the trained weights (no pretraining), and
    frozen layers stay frozen."""
    transfer.set_frozen(qnet.encoder, job.method.frozen)
    return runs.Run.resume(
        job.store.client,
        previous_id,
        local=job.out,
        log_file=runs.job_log(),
        system_metrics=job.store.system_metrics,
        flush_when=record.at_evaluation,
    )


def seat(job: Job, run: runs.Run, game: gym.Env, qnet: QNetwork, resumed: dict | None) -> tuple[loop.Seat, Evaluator]:
    """What DQN trains from: the state, fresh or from the checkpoint `resumed`, the evaluator (its floor, the random
    policy's score, logged for a new run), the checkpoint that saves into the run, the metrics that reach it."""
    cfg = job.cfg
    storage = replays.storage_for(cfg.replay_storage, job.device)
    stack = job.plugin.frame_stack()
    state = init_state(qnet, game, cfg.agent, cfg.semantics, cfg.seed, stack, storage, cfg.compile_optimizer)
    if resumed is not None:
        state.load_state_dict(resumed["state"])
        print(f"resuming MLflow run {run.id} from its checkpoint at DQN step {state.step}", flush=True)
    evaluator = job.plugin.evaluator(cfg.eval, cfg.seed)
    if resumed is None:  # the floor on the run's own test episodes, so the analysis reads it instead of playing the game
        floor = evaluator(UniformQ(int(game.action_space.n), cfg.seed))  # type: ignore[attr-defined]
        run.log_metrics({naming.random_metric(k): v for k, v in floor.items()}, 0)
    if cfg.video.record:  # after the floor: what is filmed is the agent
        evaluator = video.Filmed(
            evaluator,
            job.plugin.film(cfg.eval, cfg.seed, cfg.video),
            video.filmed_steps(cfg.video.at, cfg.train.steps, cfg.eval.every),
            lambda: state.step,
            job.out,
            lambda path: run.log_artifact(path, video.FOLDER),
        )

    def checkpoint(s: TrainState) -> None:
        resume.save_checkpoint(s, cfg, job.data, job.out, run)

    def logged(metric: str) -> list[tuple[int, float]]:  # what a resumed run had logged before its kill
        return [] if resumed is None else [(m.step, m.value) for m in run.client.get_metric_history(run.id, metric)]

    # A tuning trial's job: its pruner sees each evaluation.
    log_metrics = pruning.watched(run.log_metrics, cfg, job.store.uri, logged)
    return loop.Seat(state, game, evaluator, log_metrics, cfg.seed, checkpoint), evaluator


def schedule(cfg: DictConfig) -> Schedule:
    """DQN's steps, evaluated every `eval.every` and checkpointed every `train.checkpoint_every`."""
    return Schedule(cfg.train.steps, cfg.eval.every, cfg.train.log_every, cfg.train.checkpoint_every)


def log_evaluator_files(run: runs.Run, qnet: QNetwork, evaluator: Evaluator, out: Path) -> None:
    for path in evaluator.artifacts(qnet, out):
        run.log_artifact(path)
    evaluator.close()


def finish(job: Job, run: runs.Run, game: gym.Env, qnet: QNetwork, state: TrainState) -> None:
    """The trained policy: its weights, its MLflow model (at the final evaluation's step, so the model's
    page shows the final metrics), and where the job's time went."""
    cfg, model = job.cfg, job.names.model
    examples = np.stack([game.reset(seed=cfg.seed + i)[0] for i in range(2)])
    actions = job.plugin.action_names(game)
    game.close()
    weights = save_policy(qnet, cfg.env.network, job.out / "qnetwork.pt")
    run.log_artifact(weights)
    policy, step = qnet.cpu(), state.history[-1][0]
    run.log_model(
        lambda: mlflow_model.log_policy(
            run.client.tracking_uri, run.experiment_id, run.id, policy, examples, actions, model, step, weights
        ),
        lambda journal: mlflow_model.keep_policy(journal, examples, actions, model, step),
    )
    seconds = stopwatch.spent()
    run.log_metrics({f"perf/time/{stage}": value for stage, value in seconds.items()}, state.step)
    log.info("%s", stopwatch.line(seconds))


def summary(job: Job, run: runs.Run, state: TrainState) -> dict:
    """The job's result, printed with where to see it."""
    cfg, names = job.cfg, job.names
    step, final = state.history[-1]
    where = ui.where(ui.run_link(run.experiment_id, run.id), job.store.uri)
    print(
        f"\n{job.method.name} seed {cfg.seed} on {naming.task_of(cfg.env)}: "
        + ", ".join(f"{k}={v:.4g}" for k, v in final.items())
        + f" at DQN step {step}\n"
        f"MLflow run {run.id} in experiment {cfg.tracking.experiment}; its model: runs:/{run.id}/{names.model}\n"
        f"Open it with: {where}\n",
        flush=True,
    )
    said = naming.result_line(names.variant, cfg.seed, final, cfg.env.headline_metric)
    return {"run_id": run.id, "method": job.method.name, "step": step, **final, "said": said}


def _give_way(run: runs.Run, older: StoredRun) -> None:
    """This job's new run ends KILLED, tagged with the run of the same config another job started first."""
    run.client.set_tag(run.id, claim.SUPERSEDED, older.info.run_id)
    run.end(RunStatus.KILLED)
    log.warning(
        "MLflow run %s of the same config started first (%s): this job's run %s gives way to it",
        older.info.run_id,
        claim.holder(older),
        run.id,
    )


def run_job(cfg: DictConfig) -> dict | list[dict]:
    """The Hydra task: one job (a list of results for a lockstep group's, `launch.group`). A store that stops
    answering mid-job loses nothing (see the message)."""
    stopwatch.start_job()
    out = _output_dir()
    try:
        results = _stages(cfg, out)
    except (MlflowException, SQLAlchemyError) as error:
        if not store.is_outage(error):
            raise
        kept = ", ".join(sorted(p.name for p in out.iterdir() if p.is_file())) or "nothing yet"
        raise StoreFault(
            f"the MLflow store stopped accepting this job's data ({store.first_line(error)}). Its files are kept in {out} "
            f"({kept}); once the store answers, the same command resumes from the last uploaded checkpoint"
        ) from error
    return results if cfg.launch.group else results[0]


def _stages(cfg: DictConfig, out: Path) -> list[dict]:
    """A job's seeds: its `seed`, or a lockstep group's (`launch.group`), each planned as its own job would be
    (seed_config) and in a folder of its own. A network the lockstep does not speed up (EnvPlugin.lockstep) trains
    a group's seeds one by one."""
    if not cfg.launch.group:
        return _seats([plan(cfg, out)])
    seeds = group_seeds(cfg.launch.group)

    def planned(seed: int) -> Job:
        with provenance.replicate(seed):  # planned as its own job would be: its overrides name its seed
            return plan(seed_config(cfg, seed), _seed_folder(out, seed), grouped=True)

    if len(seeds) > 1 and not envs.plugin(cfg.env).lockstep:
        log.warning(
            "%s: K seeds in lockstep cost more than one by one for this network (benchmarks.speed --only seeds); "
            "the %d seeds of this job train one after another",
            cfg.env.name,
            len(seeds),
        )
        return [result for seed in seeds for result in _seats([planned(seed)])]
    return _seats([planned(seed) for seed in seeds])


def group_seeds(group: object) -> list[int]:
    """`launch.group` (set by the sweeper for `launch.seeds_per_process`): distinct non-negative integer seeds."""
    seeds = list(group) if isinstance(group, Sequence | ListConfig) and not isinstance(group, str) else None
    if not seeds or any(isinstance(s, bool) or not isinstance(s, int) or s < 0 for s in seeds) or len(set(seeds)) < len(seeds):
        raise ConfigError(f"launch.group={group!r}: it lists the distinct seeds (non-negative integers) one job trains together")
    return seeds


def seed_config(cfg: DictConfig, seed: int) -> DictConfig:
    """One seed's config of a lockstep group: the group's, at that seed (a run's identity has no `launch`)."""
    own = cfg.copy()
    own.seed, own.launch.group = seed, None
    return own


def _seed_folder(out: Path, seed: int) -> Path:
    folder = out / f"seed{seed}"
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def _seats(jobs: Sequence[Job]) -> list[dict]:
    """The lifecycle of K >= 1 seeds' jobs, in one process: each one's run opened (_open: a finished one reused, a
    crashed one resumed from its checkpoint, a new one pretrained first), the open ones trained together (_train),
    each finished as its own job's. A seed that fails ends FAILED alone; with K > 1 the job then fails, naming it,
    after the others have finished (SeedsFailed)."""
    results, opened = _open(jobs)
    if opened:
        try:
            results |= _train(opened)
        except SeedsFailed as failed:  # with the results of the seeds found finished before
            raise SeedsFailed(failed.failures, results | failed.results) from None
    return [results[job.cfg.seed] for job in jobs]


@dataclasses.dataclass
class Opened:
    """A job whose run is open, new or taken over, with what it trains: built, its checkpoint read."""

    job: Job
    run: runs.Run
    game: gym.Env
    qnet: QNetwork
    resumed: dict | None  # the checkpoint it continues from
    data: list[datasets.Record]  # a new run's data sets, recorded once training starts


def _open(jobs: Sequence[Job]) -> tuple[dict[int, dict], dict[int, Opened]]:
    """Each job's run, with this process its one writer (by seed: the results of runs found finished, and the runs
    opened). A run another process works on is waited for (resume.previous_run); a stopped or dead one is taken over
    before it is continued; the new runs' encoders are pretrained together (pretrain). Of two new runs of one config
    started at once, the younger gives way to the older, and its job looks again."""
    results: dict[int, dict] = {}
    opened: dict[int, Opened] = {}
    waiting = list(jobs)
    while waiting:
        fresh: list[tuple[Job, gym.Env, QNetwork, Transfer]] = []
        for job in waiting:
            with job.own():
                found = _continued(job)
            if isinstance(found, dict):
                results[job.cfg.seed] = found
                continue
            game, qnet, transfer = build(job)
            if found is None:
                fresh.append((job, game, qnet, transfer))
                continue
            previous_id, resumed = found
            run = reopen_run(job, previous_id, qnet, transfer)
            sweep.enroll(job.store, job.context, run.id, "resumed", job.names.variant)
            opened[job.cfg.seed] = Opened(job, run, game, qnet, resumed, [])
        pretrained = pretrain([(job, qnet, transfer) for job, _, qnet, transfer in fresh if job.method.pretrains])
        waiting = []
        for job, game, qnet, _ in fresh:
            with job.own():
                run, data = open_new_run(job, pretrained.get(job.cfg.seed))
            older = claim.first_claim(job.store, resume.run_tags(job.key), run.id) if job.cfg.resume else None
            if older is not None:
                _give_way(run, older)
                game.close()
                waiting.append(job)
                continue
            sweep.enroll(job.store, job.context, run.id, "ran", job.names.variant)
            opened[job.cfg.seed] = Opened(job, run, game, qnet, None, data)
    return results, opened


def _continued(job: Job) -> dict | tuple[str, dict] | None:
    """What a job's config already has in the store: a finished run's result (reported, not run again); or the
    unfinished run this process took over (another process took it first: wait for that one), with the checkpoint it
    continues from; or None, for a new run (an unfinished one without a checkpoint is closed)."""
    while (previous := resume.previous_run(job.store, job.cfg.resume, job.key)) is not None:
        if previous.info.status == "FINISHED":
            sweep.enroll(job.store, job.context, previous.info.run_id, "reused", job.names.variant)
            return resume.already_finished(job.cfg, previous, job.method.name)
        if claim.take_over(job.store, previous.info.run_id):
            resumed = resume.checkpoint_of(previous, job.store, job.cfg, job.data, job.out)
            if resumed is None:
                resume.close_orphan(job.store, previous)
                return None
            return previous.info.run_id, resumed
    return None


def _train(opened: dict[int, Opened]) -> dict[int, dict]:
    """The open runs trained, K >= 1 seeds through one loop (daqn.dqn.loop), each finished as its own job's: a seed
    that fails is its run's alone (FAILED, or KILLED if pruned), the others go on; a store outage stops them all."""
    first = next(iter(opened.values()))
    cfg = first.job.cfg
    space = first.game.observation_space
    assert space.shape is not None and space.dtype is not None
    available = psutil.virtual_memory().available
    replays.check_fits(cfg.agent.memory, space.shape, space.dtype, first.job.plugin.frame_stack(), available, len(opened))
    with contextlib.ExitStack() as every:
        seated = Seated(opened, every)
        if len(opened) > 1:
            print(f"training seeds {', '.join(map(str, opened))} in lockstep", flush=True)
        forward = precision.forward(cfg.precision, first.job.device)
        with stopwatch.stage("DQN"):
            done = loop.train(
                seated.seats, cfg.agent, cfg.semantics, schedule(cfg), seated.failed, forward, cfg.compile_optimizer
            )
        for k in done:
            seated.finish(k)
    if seated.failures:
        raise SeedsFailed(seated.failures, seated.results)
    return seated.results


class Seated:
    """The open runs of a job's seeds while they train: each seed's run and heartbeat held by a stack of its own
    (inside `every`), so that a seed that fails ends its run alone and one that finishes closes its run FINISHED."""

    def __init__(self, opened: dict[int, Opened], every: contextlib.ExitStack):
        self.opened, self.seeds = opened, list(opened)
        self.results: dict[int, dict] = {}
        self.failures: dict[int, Exception] = {}
        self.stacks: dict[int, contextlib.ExitStack] = {}
        self.seats: list[loop.Seat] = []
        self.evaluators: list[Evaluator] = []
        for seed, one in opened.items():
            stack = self.stacks[seed] = every.enter_context(contextlib.ExitStack())
            stack.enter_context(one.run)
            stack.enter_context(claim.Heartbeat(one.run.client, one.run.id))
            with one.job.own():
                if one.resumed is None:
                    record_inputs(one.job, one.run, one.data)
                trains, evaluator = seat(one.job, one.run, one.game, one.qnet, one.resumed)
            self.seats.append(trains)
            self.evaluators.append(evaluator)

    def failed(self, k: int, error: Exception) -> None:
        """Seat k's own failure (loop.train's `failed`): its run ends FAILED, or KILLED with its result if pruned."""
        if isinstance(error, (MlflowException, SQLAlchemyError)) and store.is_outage(error):
            raise error  # the store, not the seed: every run goes offline (run_job says what to do)
        if len(self.seeds) == 1 and not isinstance(error, pruning.Pruned):
            raise error  # a job of one seed fails with its error
        seed = self.seeds[k]
        self.stacks[seed].__exit__(type(error), error, error.__traceback__)
        if isinstance(error, pruning.Pruned):
            self.results[seed] = _pruned(self.opened[seed], error)
        else:
            self.failures[seed] = error
            log.error("seed %d of this job failed; the others go on", seed, exc_info=error)

    def finish(self, k: int) -> None:
        """Seat k trained: its evaluator's files, its policy and model logged, its run closed FINISHED, its result."""
        seed = self.seeds[k]
        one, state = self.opened[seed], self.seats[k].state
        log_evaluator_files(one.run, one.qnet, self.evaluators[k], one.job.out)
        finish(one.job, one.run, one.game, one.qnet, state)
        self.stacks[seed].close()
        self.results[seed] = _finished(one, state)


def _pruned(opened: Opened, pruned: pruning.Pruned) -> dict:
    """A tuning trial's run its pruner stopped: it ended KILLED, never a result, and the trial is told so."""
    job, run = opened.job, opened.run
    run.client.set_tag(run.id, "pruned", str(pruned))
    print(f"\n{job.method.name} seed {job.cfg.seed}: pruned ({pruned}); MLflow run {run.id}\n", flush=True)
    said = naming.result_line(job.names.variant, job.cfg.seed, {}, job.cfg.env.headline_metric, f"pruned ({pruned})")
    return {"run_id": run.id, "method": job.method.name, "pruned": str(pruned), "said": said}


def _finished(opened: Opened, state: TrainState) -> dict:
    record.mark_newest(opened.job.store.client, opened.job.store.experiment_id, opened.run.id, opened.job.key)
    return summary(opened.job, opened.run, state)
