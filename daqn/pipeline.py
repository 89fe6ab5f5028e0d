"""One DAQN run, top to bottom: env -> Q-network -> (corpus -> auto-encoder -> transfer) -> DQN,
or the continuation of that run after a crash (daqn.resume)."""

import dataclasses
import logging
import tempfile
from pathlib import Path

import numpy as np
import psutil
import torch
from hydra.core.hydra_config import HydraConfig
from mlflow.exceptions import MlflowException
from omegaconf import DictConfig, OmegaConf

from daqn import autoencoder, config_check, envs, optim, resume, semantics, stopwatch, torchfile, transfer
from daqn.data.contact_sheet import save_png
from daqn.dqn import explore, loop
from daqn.dqn import replay as replays
from daqn.envs.plugin import EnvPlugin
from daqn.errors import ConfigError, boolean, non_negative_int, number_in, positive_int, positive_number
from daqn.nets import AutoEncoder, QNetwork, initialise, save_policy
from daqn.tracking import claim, datasets, models, naming, provenance, runs, store, sweep, ui

log = logging.getLogger(__name__)


def validate(cfg: DictConfig, reference: DictConfig | None = None) -> EnvPlugin:
    """Fail before any work on a config that cannot run, naming the valid choices; return the env's plug-in.
    `reference`: the config the same group choices compose to (daqn.config_check), inside a Hydra job its own."""
    config_check.check(cfg, reference if reference is not None else config_check.reference())
    env = envs.plugin(cfg.env)
    env.check(cfg)
    semantics.check(cfg.semantics)
    non_negative_int(cfg.seed, "seed")
    if cfg.threads is not None:
        positive_int(cfg.threads, "threads")
    boolean(cfg.resume, "resume")
    positive_int(cfg.train.steps, "train.steps")
    positive_int(cfg.train.log_every, "train.log_every")
    non_negative_int(cfg.train.checkpoint_every, "train.checkpoint_every")
    boolean(cfg.train.checkpoint_replay, "train.checkpoint_replay")
    non_negative_int(cfg.eval.seed_offset, "eval.seed_offset")
    for key in ("max_episode_steps", "collect_envs"):
        if key in cfg.env:
            positive_int(cfg.env[key], f"env.{key}")
    agent = cfg.agent
    optim.check(agent.optimizer, agent.lr, "agent")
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
    if cfg.pretrain.corpus != "none":
        optim.check(cfg.autoencoder.optimizer, cfg.autoencoder.lr, "autoencoder")
        positive_int(cfg.autoencoder.epochs, "autoencoder.epochs")
        positive_int(cfg.autoencoder.batch_size, "autoencoder.batch_size")
        number_in(cfg.autoencoder.wait_minutes, "autoencoder.wait_minutes", 0.0, 7 * 24 * 60.0)
        autoencoder.check_augment(cfg.autoencoder.augment)
    if cfg.device.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(f"device={cfg.device} but no CUDA device is available; valid here: cpu")
    store.check_reachable(cfg.tracking.uri)
    store.check_writable(cfg.tracking)
    return env


def _output_dir() -> Path:
    if HydraConfig.initialized():
        return Path(HydraConfig.get().runtime.output_dir)
    return Path(tempfile.mkdtemp(prefix="daqn-"))


def pretrain(
    cfg: DictConfig, env: EnvPlugin, qnet: QNetwork, obs_shape: tuple, device: torch.device, out: Path
) -> tuple[dict[str, str], datasets.Record]:
    """Fit (or reuse) the auto-encoder, copy its encoder into `qnet`; return lineage tags for the
    DQN run and the corpus's data set record.

    An auto-encoder with exactly the same corpus, network, settings and seed is found through
    MLflow (tag `ae_key`) and reused, so sweeps on one tracking server train each one once; a job
    that needs one another job is training waits for it (daqn.tracking.claim).
    """
    fingerprint = env.corpus_fingerprint(cfg.pretrain)
    key = autoencoder.cache_key(cfg, fingerprint)
    corpus_data = datasets.Record(
        f"{cfg.env.name}-{cfg.pretrain.corpus}", autoencoder.corpus_key(cfg, fingerprint), env.corpus_source(cfg.pretrain)
    )
    tags = {"stage": "autoencoder", "ae_key": key}
    name = f"ae-{cfg.pretrain.corpus}-seed{cfg.seed}"

    def describe(run_id: str, experiment_id: str) -> dict[str, str]:
        used_by = ui.experiment_link(experiment_id, searchFilter=f"tags.pretrain_run_id = '{run_id}'")
        images = len(obs_shape) == 3  # vector observations get no picture
        return {
            "auto-encoder": f"corpus **{cfg.pretrain.corpus}** of {cfg.env.name}, seed {cfg.seed}, "
            f"{cfg.autoencoder.epochs} epochs; reuse key `{key}`",
            "data": f"`{corpus_data.name}` ({corpus_data.source}), digest `{corpus_data.digest}`",
            "reconstructions": "`reconstructions.png`: inputs (top) over their reconstructions (bottom)" if images else "",
            "used by": f"[the DQN runs that took its encoder]({used_by})",
        }

    def start() -> runs.Run:
        return runs.start_run(cfg, "autoencoder", name, tags={"ae_key": key} | claim.claimant(), local=out, describe=describe)

    if cfg.autoencoder.reuse:
        reused, run = claim.finished_or_claimed(cfg.tracking, tags, start, cfg.autoencoder.wait_minutes, "auto-encoder")
    else:
        reused, run = None, start()
    ae: AutoEncoder
    if reused:
        ae = autoencoder.load(cfg.env.network, obs_shape, store.download(reused, "autoencoder.pt", out, cfg.tracking.uri), device)
        run_id = reused
        log.info("reusing auto-encoder of MLflow run %s (ae_key %s)", reused, key)
    else:
        assert run is not None
        with run, claim.Heartbeat(run):
            with stopwatch.stage("data"):
                corpus = env.corpus(cfg.pretrain, cfg.seed)
            corpus_data = dataclasses.replace(corpus_data, profile={"samples": len(corpus), "shape": list(corpus.shape[1:])})
            run.log_inputs([corpus_data])
            run.log_params(runs.flatten(OmegaConf.masked_copy(cfg, ["env", "pretrain", "autoencoder", "seed"])))
            with stopwatch.stage("auto-encoder"):
                ae = autoencoder.fit(
                    cfg.env.network, corpus, cfg.autoencoder, cfg.seed, device, run.log_metrics, cfg.semantics.init
                )
            torchfile.save(ae.state_dict(), out / "autoencoder.pt", "auto-encoder")
            run.log_artifact(out / "autoencoder.pt")
            shown = env.reconstruction_inputs(corpus)
            if shown is not None:
                run.log_artifact(save_png(autoencoder.reconstruction_grid(ae, shown, device), out / "reconstructions.png"))
        run_id = run.id
    copied = transfer.copy(ae.encoder, qnet.encoder, cfg.transfer.depth, cfg.transfer.freeze)
    lineage = {"pretrain_run_id": run_id, "pretrain_reused": str(bool(reused)).lower(), "transferred_layers": ",".join(copied)}
    return lineage, dataclasses.replace(corpus_data, context="pretraining")


def describe_dqn(cfg: DictConfig, method: str, model: str, lineage: dict[str, str], data: list[datasets.Record]):
    """The DQN run's description: what it is, where its encoder and data come from, where its model is."""

    def describe(run_id: str, experiment_id: str) -> dict[str, str]:
        items = {"run": f"**{method}**, seed {cfg.seed}, on {cfg.env.name}; headline metric `{cfg.env.headline_metric}`"}
        if lineage:
            reused = " (reused)" if lineage["pretrain_reused"] == "true" else ""
            items["encoder"] = (
                f"from [its auto-encoder run]({ui.run_link(experiment_id, lineage['pretrain_run_id'])}){reused}; "
                f"layers copied: {lineage['transferred_layers']}"
            )
        else:
            items["encoder"] = "randomly initialised (no pretraining)"
        items["data"] = ", ".join(f"`{d.name}` ({d.context}, digest `{d.digest}`)" for d in data) or "the env itself"
        items["model"] = f"`{model}` under Models: `runs:/{run_id}/{model}`"
        items["compare"] = f"[all methods side by side]({ui.experiment_link(experiment_id, viewStateShareKey=ui.VIEW_KEY)})"
        return items

    return describe


def initial_qnetwork(cfg: DictConfig, env) -> QNetwork:
    """The Q-network before any transfer: the same for every method of a seed, so comparisons are paired."""
    torch.manual_seed(cfg.seed)
    qnet = QNetwork(cfg.env.network, env.observation_space.shape, env.action_space.n)
    return initialise(qnet, cfg.semantics.init)


def run(cfg: DictConfig) -> dict:
    stopwatch.start_job()
    out = _output_dir()
    try:
        return _run(cfg, out)
    except MlflowException as error:
        if not store.is_outage(error):
            raise
        kept = ", ".join(sorted(p.name for p in out.iterdir() if p.is_file())) or "nothing yet"
        raise RuntimeError(
            f"the MLflow store stopped accepting this job's data ({str(error)[:300]}). Its files are kept in {out} "
            f"({kept}); once the store answers, the same command resumes from the last uploaded checkpoint"
        ) from error


def _run(cfg: DictConfig, out: Path) -> dict:
    plugin = validate(cfg)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    device = torch.device(cfg.device)
    method = naming.method_name(cfg.pretrain, cfg.transfer)
    variant = naming.variant_name(method, sweep.job_context(cfg).swept, provenance.hydra_overrides())
    model = models.model_name(variant, cfg.seed)
    data_fingerprint = plugin.data_fingerprint(cfg.pretrain)
    key = resume.run_key(cfg, data_fingerprint)

    previous = resume.previous_run(cfg, key)
    if previous is not None and previous.info.status == "FINISHED":
        sweep.enroll(cfg, previous.info.run_id, "reused", variant)
        return resume.already_finished(cfg, previous, method)
    resumed = resume.checkpoint_of(previous, cfg, data_fingerprint, out) if previous is not None else None
    if previous is not None and resumed is None:
        resume.close_orphan(cfg, previous)

    env = plugin.make()
    space = env.observation_space
    assert space.shape is not None and space.dtype is not None
    replays.check_fits(cfg.agent.memory, space.shape, space.dtype, plugin.frame_stack(), psutil.virtual_memory().available)
    qnet = initial_qnetwork(cfg, env).to(device)
    transfer.resolve_depth(cfg.transfer.depth, qnet.encoder)  # reject a bad depth before any work
    obs_shape = tuple(qnet.obs_shape)
    if cfg.pretrain.corpus != "none":
        AutoEncoder(cfg.env.network, obs_shape)  # reject a network the AE cannot mirror, too

    data = plugin.data_sets()
    if resumed is None:
        lineage: dict[str, str] = {}
        if cfg.pretrain.corpus != "none":
            lineage, corpus_data = pretrain(cfg, plugin, qnet, obs_shape, device, out)
            data.append(corpus_data)
        tags = lineage | {
            "semantics": semantics.label(cfg.semantics),
            "run_key": key,
            "protocol": resume.protocol_key(cfg, data_fingerprint),
            "job_folder": str(out),  # where a verified copy of its checkpoint is, should the store's be damaged
        }
        describe = describe_dqn(cfg, method, model, lineage, data)
        run = runs.start_run(cfg, "dqn", f"{method}-seed{cfg.seed}", tags=tags, local=out, describe=describe)
    else:  # the checkpoint holds the trained weights: no pretraining; frozen layers stay frozen
        assert previous is not None
        transfer.set_frozen(qnet.encoder, cfg.transfer.depth, cfg.transfer.freeze and cfg.pretrain.corpus != "none")
        run = runs.Run.resume(
            store.client_for(cfg.tracking)[0], previous.info.run_id, local=out, log_file=runs.job_log(),
            system_metrics=runs.system_metrics(cfg.tracking),
        )  # fmt: skip
    sweep.enroll(cfg, run.id, "ran" if resumed is None else "resumed", variant)
    with run:
        if resumed is None:
            run.log_params(runs.flatten(cfg) | {"overrides": " ".join(provenance.hydra_overrides())})
            (out / "config.yaml").write_text(OmegaConf.to_yaml(cfg, resolve=True))
            (out / "overrides.yaml").write_text(OmegaConf.to_yaml(provenance.hydra_overrides()))
            run.log_artifact(out / "config.yaml")
            run.log_artifact(out / "overrides.yaml")
            if data:
                run.log_inputs(data)
            for path in plugin.artifacts(out):
                run.log_artifact(path)

        state = loop.init_state(qnet, env, cfg.agent, cfg.semantics, cfg.seed, plugin.frame_stack())
        if resumed is not None:
            state.load_state_dict(resumed["state"])
            print(f"resuming MLflow run {run.id} from its checkpoint at DQN step {state.step}", flush=True)
        evaluator = plugin.evaluator(cfg)

        def checkpoint(s: loop.TrainState) -> None:
            resume.save_checkpoint(s, cfg, data_fingerprint, out, run)

        with stopwatch.stage("DQN"):
            loop.train(
                state, env, cfg.agent, cfg.semantics, cfg.train.steps, evaluator, run.log_metrics,
                eval_every=cfg.eval.every, log_every=cfg.train.log_every, seed=cfg.seed,
                checkpoint=checkpoint, checkpoint_every=cfg.train.checkpoint_every,
            )  # fmt: skip
        for path in evaluator.artifacts(qnet, out):
            run.log_artifact(path)
        evaluator.close()
        examples = np.stack([env.reset(seed=cfg.seed + i)[0] for i in range(2)])
        actions = plugin.action_names(env)
        env.close()
        weights = save_policy(qnet, cfg.env.network, out / "qnetwork.pt")
        run.log_artifact(weights)
        run.log_policy(qnet.cpu(), examples, actions, model, state.history[-1][0], weights)
        seconds = stopwatch.spent()
        run.log_metrics({f"perf/time/{stage}": value for stage, value in seconds.items()}, state.step)
        log.info("%s", stopwatch.line(seconds))
    resume.mark_newest(cfg, key, run.id)

    step, final = state.history[-1]
    uri = store.tracking_uri(cfg.tracking.uri)
    where = ui.where(ui.run_link(run.experiment_id, run.id), uri)
    print(
        f"\n{method} seed {cfg.seed} on {cfg.env.name}: "
        + ", ".join(f"{k}={v:.4g}" for k, v in final.items()) + f" at DQN step {step}\n"
        f"MLflow run {run.id} in experiment {cfg.tracking.experiment}; its model: runs:/{run.id}/{model}\n"
        f"Open it with: {where}\n",
        flush=True,
    )  # fmt: skip
    return {"run_id": run.id, "method": method, "step": step, **final}
