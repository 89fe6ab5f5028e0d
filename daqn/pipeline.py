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

import gymnasium as gym
import numpy as np
import psutil
import torch
from hydra.core.hydra_config import HydraConfig
from mlflow.entities import Run as StoredRun
from mlflow.entities import RunStatus
from mlflow.exceptions import MlflowException
from omegaconf import DictConfig, OmegaConf
from sqlalchemy.exc import SQLAlchemyError

from daqn import config_check, envs, machine, optim, precision, pretraining, resume, semantics, stopwatch, torchfile, video
from daqn.corpora import Corpus
from daqn.data import augment, datasets
from daqn.data.contact_sheet import save_png
from daqn.dqn import explore, lockstep, loop
from daqn.dqn import replay as replays
from daqn.envs.plugin import EnvPlugin
from daqn.errors import ConfigError, SeedsFailed, StoreFault, boolean, non_negative_int, number_in, positive_int, positive_number
from daqn.evaluate import Evaluator
from daqn.nets import EncoderModel, QNetwork, initialise
from daqn.objectives import Objective
from daqn.policy import mlflow_model
from daqn.policy.baselines import UniformQ
from daqn.policy.files import save_policy
from daqn.study import naming, pruning, record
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


def validate(cfg: DictConfig, reference: DictConfig | None = None) -> tuple[EnvPlugin, Corpus, Objective]:
    """Fail before any work on a config that cannot run, naming the valid choices; return the env's
    plug-in, the corpus and the objective. `reference`: the config the same group choices compose to
    (daqn.config_check), inside a Hydra job its own."""
    config_check.check(cfg, reference if reference is not None else config_check.reference())
    plugin = envs.plugin(cfg.env)
    envs.check_id(cfg.env.id)
    plugin.settle()
    store.check_experiment_name(cfg.tracking.experiment)
    corpus, objective = Corpus.of(cfg.pretrain), Objective.of(cfg.pretrain.objective)
    corpus.check(plugin)
    plugin.check(cfg.eval)
    semantics.check(cfg.semantics)
    precision.check(cfg.precision)
    replays.storage_for(cfg.replay_storage, torch.device("cpu"))  # refuses an unknown choice before any work
    non_negative_int(cfg.seed, "seed")
    if cfg.threads is not None:
        positive_int(cfg.threads, "threads")
    boolean(cfg.resume, "resume")
    boolean(cfg.compile_optimizer, "compile_optimizer")
    if cfg.compile_optimizer:
        optim.check_compiler()
    _check_training(cfg.train, cfg.eval)
    video.check(cfg.video, cfg.train.steps, cfg.eval.every, plugin.can_film() if cfg.video.record else True, cfg.env.name,
                envs.filmable)  # fmt: skip
    if cfg.video.record:
        plugin.check_film()
    _check_agent(cfg.agent)
    if corpus.pretrains:
        _check_autoencoder(cfg.autoencoder)
        objective.check()
    for key in ("max_episode_steps", "collect_envs"):
        if cfg.env.get(key) is not None:  # (env=gym: null is the env's own time limit)
            positive_int(cfg.env[key], f"env.{key}")
    if cfg.device.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(f"device={cfg.device} but no CUDA device is available; valid here: cpu")
    store.check_reachable(cfg.tracking.uri)
    store.check_writable(cfg.tracking)
    return plugin, corpus, objective


def _check_training(train: DictConfig, evaluation: DictConfig) -> None:
    positive_int(train.steps, "train.steps")
    positive_int(train.log_every, "train.log_every")
    non_negative_int(train.checkpoint_every, "train.checkpoint_every")
    boolean(train.checkpoint_replay, "train.checkpoint_replay")
    non_negative_int(evaluation.seed_offset, "eval.seed_offset")
    if evaluation.every > train.steps:  # (the env's plug-in has checked it is a positive integer)
        raise ConfigError(
            f"eval.every={evaluation.every} is more than train.steps={train.steps}: the run would be tested only at "
            f"its first and last step, with no curve between; set eval.every to at most {train.steps}"
        )


def _check_agent(agent: DictConfig) -> None:
    optim.check(agent.optimizer, agent.lr, "agent", agent.get("optimizer_options"))
    explore.check(agent.exploration)
    number_in(agent.gamma, "agent.gamma", 0.0, 1.0)
    positive_int(agent.memory, "agent.memory")
    positive_int(agent.batch_size, "agent.batch_size")
    positive_int(agent.train_interval, "agent.train_interval")
    non_negative_int(agent.warmup, "agent.warmup")
    boolean(agent.double_dqn, "agent.double_dqn")
    # keras-rl: target_update >= 1 copies every that many steps, < 1 is a soft update's rate; 0 never updates
    positive_number(agent.target_update, "agent.target_update")
    positive_number(agent.delta_clip, "agent.delta_clip")
    positive_number(agent.grad_clip, "agent.grad_clip", none="no clipping")
    if agent.batch_size > agent.memory:
        raise ConfigError(f"agent.batch_size={agent.batch_size} must be at most agent.memory={agent.memory}")


def _check_autoencoder(ae: DictConfig) -> None:
    optim.check(ae.optimizer, ae.lr, "autoencoder")
    positive_int(ae.epochs, "autoencoder.epochs")
    positive_int(ae.batch_size, "autoencoder.batch_size")
    number_in(ae.wait_minutes, "autoencoder.wait_minutes", 0.0, 7 * 24 * 60.0)
    augment.check_augment(ae.augment)


def _output_dir() -> Path:
    if HydraConfig.initialized():
        return Path(HydraConfig.get().runtime.output_dir)
    return Path(tempfile.mkdtemp(prefix="daqn-"))


def _method(cfg: DictConfig, corpus: Corpus, objective: Objective) -> Method:
    return Method.of(corpus.pretrains, corpus.name, None if objective.is_default else objective.name, cfg.transfer)


def method_of(cfg: DictConfig) -> Method:
    """The method a config trains, as its job names and tags it (the README's methods table is tested with it)."""
    _, corpus, objective = validate(cfg)
    return _method(cfg, corpus, objective)


def plan(cfg: DictConfig, out: Path) -> Job:
    plugin, corpus, objective = validate(cfg)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    opened = Store.open(cfg.tracking)
    context = record.job_context(cfg, opened)
    method = _method(cfg, corpus, objective)
    names = Names.of(method, cfg.seed, context.swept, provenance.hydra_overrides())
    data = resume.data_fingerprint(plugin, corpus)
    key = resume.run_key(cfg, data)
    return Job(cfg, plugin, corpus, objective, method, opened, context, names, data, key, out, torch.device(cfg.device))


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


def pretrain(job: Job, qnet: QNetwork, transfer: Transfer, trained_here: frozenset[str] = frozenset()
             ) -> tuple[dict[str, str], datasets.Record]:  # fmt: skip
    """Fit (or reuse) the auto-encoder, copy its encoder into `qnet`; return lineage tags for the
    DQN run and the corpus's data set record. `trained_here`: pretraining runs this job trained before
    (a lockstep group's, _pretrain_together), taken from the store but not reused from another job.

    An auto-encoder with exactly the same corpus, network, settings and seed is found through
    MLflow (tag `ae_key`) and reused, so sweeps on one tracking server train each one once; a job
    that needs one another job is training waits for it (daqn.tracking.claim).
    """
    key, corpus_data, reused, run = _claim_pretraining(job, qnet.obs_shape)
    if reused:
        weights = job.store.download(reused, "autoencoder.pt", job.out)
        ae = pretraining.load(job.objective, job.cfg.env.network, qnet.obs_shape, weights, job.device)
        log.info("reusing auto-encoder of MLflow run %s (ae_key %s)", reused, key)
    else:
        assert run is not None
        ae, corpus_data = _pretrain(job, run, corpus_data)
    copied = transfer.copy(ae.encoder, qnet.encoder)
    lineage = {
        "pretrain_run_id": reused or run.id,  # type: ignore[union-attr]
        "pretrain_reused": str(bool(reused) and reused not in trained_here).lower(),
        "transferred_layers": ",".join(copied),
    }
    return lineage, dataclasses.replace(corpus_data, context="pretraining")


def _claim_pretraining(job: Job, obs_shape: tuple) -> tuple[str, datasets.Record, str | None, runs.Run | None]:
    """The auto-encoder's key and corpus record, and either a finished run of it to reuse (its id) or a new
    pretraining run this job owns (claimed, so that other jobs wait for it: autoencoder.reuse)."""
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
        return key, corpus_data, reused, run
    return key, corpus_data, None, start()


def _pretraining_name(job: Job) -> str:
    """`ae-all` for the paper's auto-encoder, `vae-all` (the objective's name) for another."""
    return f"{job.objective.name}-{job.corpus.name}"


def _pretrain(job: Job, run: runs.Run, corpus_data: datasets.Record) -> tuple[EncoderModel, datasets.Record]:
    """Pretrain in its own MLflow run: its corpus, params, loss curves, weights and a picture of what it learnt."""
    cfg = job.cfg
    with run, claim.Heartbeat(run.client, run.id):
        observations, corpus_data = _pretraining_inputs(job, run, corpus_data)
        with stopwatch.stage("auto-encoder"):
            ae = pretraining.fit(
                job.objective, cfg.env.network, observations, cfg.autoencoder, cfg.seed, job.device, run.log_metrics,
                cfg.semantics.init, job.corpus.stride(job.plugin), cfg.precision,
            )  # fmt: skip
        _publish_pretrained(job, run, ae, observations)
    return ae, corpus_data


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


def _pretrain_together(cfg: DictConfig, out: Path, seeds: Sequence[int]) -> frozenset[str]:
    """A lockstep group's new auto-encoders trained as one (pretraining.fit_together), each in its own pretraining
    run as its seed's own job would train it; each seed's job then takes its own from the store (`autoencoder.reuse`).
    Only where the model `fits_together` and for seeds with no DQN run yet (one to reuse or resume needs none); the
    others, and all of them should the joint fit fail, pretrain seed by seed. The ids of the runs trained here."""
    if not (cfg.autoencoder.reuse and method_of(cfg).pretrains):  # decided before any store is opened
        return frozenset()
    with provenance.replicate(seeds[0]):  # planned as its own job would be: its overrides name its seed
        first = plan(seed_config(cfg, seeds[0]), _seed_folder(out, seeds[0]))
    game = first.plugin.make()
    shape = game.observation_space.shape
    game.close()
    assert shape is not None
    if not pretraining.fits_together(first.objective, cfg.env.network, shape, cfg.autoencoder, cfg.precision):
        return frozenset()
    claimed: list[tuple[Job, runs.Run, datasets.Record]] = []
    for seed in seeds:
        with provenance.replicate(seed):
            job = first if seed == seeds[0] else plan(seed_config(cfg, seed), _seed_folder(out, seed))
            if resume.previous_run(job.store, cfg.resume, job.key) is None:
                _, corpus_data, _, run = _claim_pretraining(job, shape)
                if run is not None:  # else a finished one to reuse
                    claimed.append((job, run, corpus_data))
    if not claimed:
        return frozenset()
    together = [job.cfg.seed for job, _, _ in claimed]
    try:
        with contextlib.ExitStack() as every:
            for _, run, _ in claimed:
                every.enter_context(run)
                every.enter_context(claim.Heartbeat(run.client, run.id))
            corpora = []
            for job, run, corpus_data in claimed:
                with provenance.replicate(job.cfg.seed):
                    corpora.append(_pretraining_inputs(job, run, corpus_data)[0])
            print(f"pretraining seeds {', '.join(map(str, together))} together", flush=True)
            with stopwatch.stage("auto-encoder"):
                models = pretraining.fit_together(first.objective, cfg.env.network, corpora, cfg.autoencoder, together,
                                                  first.device, [run.log_metrics for _, run, _ in claimed],
                                                  cfg.semantics.init)  # fmt: skip
            for (job, run, _), ae, observations in zip(claimed, models, corpora, strict=True):
                _publish_pretrained(job, run, ae, observations)
    except Exception as error:  # their runs ended FAILED; a seed that fails alone too says why in its own job
        log.warning("pretraining seeds %s together failed (%s); each pretrains alone", together, error)
        return frozenset()
    return frozenset(run.id for _, run, _ in claimed)


def open_new_run(job: Job, qnet: QNetwork, transfer: Transfer, trained_here: frozenset[str] = frozenset()
                 ) -> tuple[runs.Run, list[datasets.Record]]:  # fmt: skip
    """Pretrain (when the method does), then the DQN run with its lineage, identity and description;
    the data sets it reads."""
    cfg = job.cfg
    data = job.plugin.data_sets()
    lineage: dict[str, str] = {}
    if job.method.pretrains:
        lineage, corpus_data = pretrain(job, qnet, transfer, trained_here)
        data.append(corpus_data)
    tags = lineage | {
        "objective": job.objective.name if job.method.pretrains else "none",
        "semantics": semantics.label(cfg.semantics),
        "run_key": job.key,
        "protocol": resume.protocol_key(cfg, job.data),
        "job_folder": str(job.out),  # where a verified copy of its checkpoint is, should the store's be damaged
        **claim.claimant(),  # this process writes it (daqn.tracking.claim)
        **machine.tags(job.device),  # the same seed takes another path on another CPU
    }
    name = f"{job.method.name}-seed{cfg.seed}"
    run = record.start(cfg, job.store, job.context, "dqn", name, tags | job.method.tags(), job.out, job.names)
    record.describe(run, job.context, record.dqn_notes(run, cfg, job.method, job.names, lineage, data, tags["protocol"]))
    return run, data


def record_inputs(job: Job, run: runs.Run, data: list[datasets.Record]) -> None:
    """A new run's params, resolved config and overrides, data sets, and the files that show what the agent sees."""
    cfg = job.cfg
    overrides = provenance.hydra_overrides()
    run.log_params(runs.flatten(cfg) | {"overrides": " ".join(overrides)})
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
    return runs.Run.resume(job.store.client, previous_id, local=job.out, log_file=runs.job_log(),
                           system_metrics=job.store.system_metrics, flush_when=record.at_evaluation)  # fmt: skip


def seat(job: Job, run: runs.Run, game: gym.Env, qnet: QNetwork, resumed: dict | None) -> tuple[lockstep.Seat, Evaluator]:
    """What DQN trains from: the state, fresh or from the checkpoint `resumed`, the evaluator (its floor, the random
    policy's score, logged for a new run), the checkpoint that saves into the run, the metrics that reach it."""
    cfg = job.cfg
    storage = replays.storage_for(cfg.replay_storage, job.device)
    stack = job.plugin.frame_stack()
    state = loop.init_state(qnet, game, cfg.agent, cfg.semantics, cfg.seed, stack, storage, cfg.compile_optimizer)
    if resumed is not None:
        state.load_state_dict(resumed["state"])
        print(f"resuming MLflow run {run.id} from its checkpoint at DQN step {state.step}", flush=True)
    evaluator = job.plugin.evaluator(cfg.eval, cfg.seed)
    if resumed is None:  # the floor on the run's own test episodes, so the analysis reads it instead of playing the game
        floor = evaluator(UniformQ(int(game.action_space.n), cfg.seed))  # type: ignore[attr-defined]
        run.log_metrics({naming.random_metric(k): v for k, v in floor.items()}, 0)
    if cfg.video.record:  # after the floor: what is filmed is the agent
        evaluator = video.Filmed(evaluator, job.plugin.film(cfg.eval, cfg.seed, cfg.video),
                                 video.filmed_steps(cfg.video.at, cfg.train.steps, cfg.eval.every), lambda: state.step,
                                 job.out, lambda path: run.log_artifact(path, video.FOLDER))  # fmt: skip

    def checkpoint(s: loop.TrainState) -> None:
        resume.save_checkpoint(s, cfg, job.data, job.out, run)

    def logged(metric: str) -> list[tuple[int, float]]:  # what a resumed run had logged before its kill
        return [] if resumed is None else [(m.step, m.value) for m in run.client.get_metric_history(run.id, metric)]

    # A tuning trial's job: its pruner sees each evaluation.
    log_metrics = pruning.watched(run.log_metrics, cfg, job.store.uri, logged)
    return lockstep.Seat(state, game, evaluator, log_metrics, cfg.seed, checkpoint), evaluator


def schedule(cfg: DictConfig) -> loop.Schedule:
    """DQN's steps, evaluated every `eval.every` and checkpointed every `train.checkpoint_every`."""
    return loop.Schedule(cfg.train.steps, cfg.eval.every, cfg.train.log_every, cfg.train.checkpoint_every)


def train(job: Job, run: runs.Run, game: gym.Env, qnet: QNetwork, resumed: dict | None) -> loop.TrainState:
    """DQN from the start or from the checkpoint `resumed`; the evaluator's files are logged at the end."""
    cfg = job.cfg
    trains, evaluator = seat(job, run, game, qnet, resumed)
    with stopwatch.stage("DQN"):
        loop.train(
            trains.state, game, cfg.agent, cfg.semantics, schedule(cfg), evaluator, trains.log_metrics, cfg.seed,
            trains.checkpoint, precision.forward(cfg.precision, job.device),
        )  # fmt: skip
    log_evaluator_files(run, qnet, evaluator, job.out)
    return trains.state


def log_evaluator_files(run: runs.Run, qnet: QNetwork, evaluator: Evaluator, out: Path) -> None:
    for path in evaluator.artifacts(qnet, out):
        run.log_artifact(path)
    evaluator.close()


def finish(job: Job, run: runs.Run, game: gym.Env, qnet: QNetwork, state: loop.TrainState) -> None:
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


def summary(job: Job, run: runs.Run, state: loop.TrainState) -> dict:
    """The job's result, printed with where to see it."""
    cfg, names = job.cfg, job.names
    step, final = state.history[-1]
    where = ui.where(ui.run_link(run.experiment_id, run.id), job.store.uri)
    print(
        f"\n{job.method.name} seed {cfg.seed} on {cfg.env.name}: "
        + ", ".join(f"{k}={v:.4g}" for k, v in final.items()) + f" at DQN step {step}\n"
        f"MLflow run {run.id} in experiment {cfg.tracking.experiment}; its model: runs:/{run.id}/{names.model}\n"
        f"Open it with: {where}\n",
        flush=True,
    )  # fmt: skip
    return {"run_id": run.id, "method": job.method.name, "step": step, **final}


def _give_way(run: runs.Run, older: StoredRun) -> None:
    """This job's new run ends KILLED, tagged with the run of the same config another job started first."""
    run.client.set_tag(run.id, claim.SUPERSEDED, older.info.run_id)
    run.end(RunStatus.KILLED)
    log.warning("MLflow run %s of the same config started first (%s): this job's run %s gives way to it",
                older.info.run_id, claim.holder(older), run.id)  # fmt: skip


def run_job(cfg: DictConfig) -> dict | list[dict]:
    """The Hydra task: one job. A store that stops answering mid-job loses nothing (see the message)."""
    stopwatch.start_job()
    out = _output_dir()
    try:
        return _group_stages(cfg, out) if cfg.launch.group else _stages(cfg, out)
    except (MlflowException, SQLAlchemyError) as error:
        if not store.is_outage(error):
            raise
        kept = ", ".join(sorted(p.name for p in out.iterdir() if p.is_file())) or "nothing yet"
        raise StoreFault(
            f"the MLflow store stopped accepting this job's data ({store.first_line(error)}). Its files are kept in {out} "
            f"({kept}); once the store answers, the same command resumes from the last uploaded checkpoint"
        ) from error


@dataclasses.dataclass
class Opened:
    """A job whose run is open, new or taken over, with what it trains: built, its checkpoint read."""

    job: Job
    run: runs.Run
    game: gym.Env
    qnet: QNetwork
    resumed: dict | None  # the checkpoint it continues from
    data: list[datasets.Record]  # a new run's data sets, recorded once training starts


def _open(cfg: DictConfig, out: Path, trained_here: frozenset[str] = frozenset()) -> Opened | dict:
    """A job's run, with this process its one writer: a run another process works on is waited for
    (resume.previous_run); a stopped or dead one is taken over before it is continued; of two new runs
    of one config started at once, the younger gives way to the older. A run already finished is the
    result (a dict), reused."""
    job = plan(cfg, out)
    previous = resume.previous_run(job.store, cfg.resume, job.key)
    if previous is not None and previous.info.status == "FINISHED":
        sweep.enroll(job.store, job.context, previous.info.run_id, "reused", job.names.variant)
        return resume.already_finished(cfg, previous, job.method.name)
    if previous is not None and not claim.take_over(job.store, previous.info.run_id):
        return _open(cfg, out, trained_here)  # another job took it over first: wait for that one
    resumed = resume.checkpoint_of(previous, job.store, cfg, job.data, out) if previous is not None else None
    if previous is not None and resumed is None:
        resume.close_orphan(job.store, previous)

    game, qnet, transfer = build(job)
    data: list[datasets.Record] = []
    if resumed is None:
        run, data = open_new_run(job, qnet, transfer, trained_here)
        older = claim.first_claim(job.store, resume.run_tags(job.key), run.id) if cfg.resume else None
        if older is not None:
            _give_way(run, older)
            return _open(cfg, out, trained_here)
    else:
        assert previous is not None
        run = reopen_run(job, previous.info.run_id, qnet, transfer)
    sweep.enroll(job.store, job.context, run.id, "ran" if resumed is None else "resumed", job.names.variant)
    return Opened(job, run, game, qnet, resumed, data)


def _pruned(opened: Opened, pruned: pruning.Pruned) -> dict:
    """A tuning trial's run its pruner stopped: it ended KILLED, never a result, and the trial is told so."""
    job, run = opened.job, opened.run
    run.client.set_tag(run.id, "pruned", str(pruned))
    print(f"\n{job.method.name} seed {job.cfg.seed}: pruned ({pruned}); MLflow run {run.id}\n", flush=True)
    return {"run_id": run.id, "method": job.method.name, "pruned": str(pruned)}


def _finished(opened: Opened, state: loop.TrainState) -> dict:
    record.mark_newest(opened.job.store.client, opened.job.store.experiment_id, opened.run.id, opened.job.key)
    return summary(opened.job, opened.run, state)


def _stages(cfg: DictConfig, out: Path) -> dict:
    """The stages of one job: its run opened (_open), trained, finished."""
    opened = _open(cfg, out)
    if isinstance(opened, dict):
        return opened
    job, run = opened.job, opened.run
    try:
        with run, claim.Heartbeat(run.client, run.id):
            if opened.resumed is None:
                record_inputs(job, run, opened.data)
            state = train(job, run, opened.game, opened.qnet, opened.resumed)
            finish(job, run, opened.game, opened.qnet, state)
    except pruning.Pruned as pruned:
        return _pruned(opened, pruned)
    return _finished(opened, state)


def seed_config(cfg: DictConfig, seed: int) -> DictConfig:
    """One seed's config of a lockstep group: the group's, at that seed (a run's identity has no `launch`)."""
    own = cfg.copy()
    own.seed, own.launch.group = seed, None
    return own


def _group_stages(cfg: DictConfig, out: Path) -> list[dict]:
    """The seeds of `launch.group` in one process (daqn.dqn.lockstep): each seed's run opened as its own job's would
    be (a finished one reused, a crashed one resumed from its checkpoint), then the open ones trained in lockstep,
    each finished as its own job's. A seed that fails ends FAILED alone; the job then fails, naming it, after the
    others have finished. A network the lockstep does not speed up (EnvPlugin.lockstep) trains its seeds one by one."""
    seeds = list(lockstep.check_group(cfg.launch.group))
    if not envs.plugin(cfg.env).lockstep:
        log.warning("%s: K seeds in lockstep cost more than one by one for this network (benchmarks.speed --only seeds); "
                    "the %d seeds of this job train one after another", cfg.env.name, len(seeds))  # fmt: skip
        one_by_one = []
        for seed in seeds:
            with provenance.replicate(seed):
                one_by_one.append(_stages(seed_config(cfg, seed), _seed_folder(out, seed)))
        return one_by_one
    results: dict[int, dict] = {}
    opened: dict[int, Opened] = {}
    trained_here = _pretrain_together(cfg, out, seeds)
    for seed in seeds:
        with provenance.replicate(seed):
            got = _open(seed_config(cfg, seed), _seed_folder(out, seed), trained_here)
        if isinstance(got, dict):
            results[seed] = got
        else:
            opened[seed] = got
    if opened:
        try:
            results |= _train_group(cfg, opened)
        except SeedsFailed as failed:  # with the results of the seeds found finished before
            raise SeedsFailed(failed.failures, results | failed.results) from None
    return [results[seed] for seed in seeds]


def _seed_folder(out: Path, seed: int) -> Path:
    folder = out / f"seed{seed}"
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def _train_group(cfg: DictConfig, opened: dict[int, Opened]) -> dict[int, dict]:
    first = next(iter(opened.values()))
    game = first.game
    space = game.observation_space
    assert space.shape is not None and space.dtype is not None
    replays.check_fits(cfg.agent.memory, space.shape, space.dtype, first.job.plugin.frame_stack(),
                       psutil.virtual_memory().available, replicates=len(opened))  # fmt: skip
    seeds = list(opened)
    results: dict[int, dict] = {}
    failures: dict[int, Exception] = {}
    with contextlib.ExitStack() as every:
        stacks: dict[int, contextlib.ExitStack] = {}
        seats, evaluators = [], []
        for seed, one in opened.items():
            stacks[seed] = every.enter_context(contextlib.ExitStack())
            stacks[seed].enter_context(one.run)
            stacks[seed].enter_context(claim.Heartbeat(one.run.client, one.run.id))
            with provenance.replicate(seed):
                if one.resumed is None:
                    record_inputs(one.job, one.run, one.data)
                trains, evaluator = seat(one.job, one.run, one.game, one.qnet, one.resumed)
            seats.append(trains)
            evaluators.append(evaluator)

        def failed(k: int, error: Exception) -> None:
            if isinstance(error, (MlflowException, SQLAlchemyError)) and store.is_outage(error):
                raise error  # the store, not the seed: every run goes offline (run_job says what to do)
            seed = seeds[k]
            stacks[seed].__exit__(type(error), error, error.__traceback__)  # its run ends FAILED (KILLED if pruned)
            if isinstance(error, pruning.Pruned):
                results[seed] = _pruned(opened[seed], error)
            else:
                failures[seed] = error
                log.error("seed %d of this job failed; the others go on", seed, exc_info=error)

        print(f"training seeds {', '.join(map(str, seeds))} in lockstep", flush=True)
        with stopwatch.stage("DQN"):
            done = lockstep.train_group(seats, cfg.agent, cfg.semantics, schedule(cfg), failed,
                                        precision.forward(cfg.precision, first.job.device), cfg.compile_optimizer)  # fmt: skip
        for k in done:
            seed, one = seeds[k], opened[seeds[k]]
            log_evaluator_files(one.run, one.qnet, evaluators[k], one.job.out)
            finish(one.job, one.run, one.game, one.qnet, seats[k].state)
            stacks[seed].close()  # its run ends FINISHED
            results[seed] = _finished(one, seats[k].state)
    if failures:
        raise SeedsFailed(failures, results)
    return results
