"""One DAQN run, top to bottom: env -> Q-network -> (corpus -> auto-encoder -> transfer) -> DQN."""

import logging
import tempfile
from pathlib import Path

import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from daqn import autoencoder, envs, evaluate, semantics, tracking, transfer
from daqn.data import corpora, images
from daqn.dqn import loop
from daqn.errors import ConfigError
from daqn.nets import QNetwork, initialise, save_policy

log = logging.getLogger(__name__)


def validate(cfg: DictConfig) -> None:
    """Fail before any work on a config that cannot run, naming the valid choices."""
    corpora.check(cfg.pretrain, cfg.env)
    semantics.check(cfg.semantics)
    if cfg.train.steps < 1 or cfg.eval.every < 1 or cfg.train.log_every < 1:
        raise ConfigError("train.steps, eval.every and train.log_every must be positive integers")
    if not 1 <= cfg.agent.batch_size <= cfg.agent.memory:
        raise ConfigError(f"agent.batch_size={cfg.agent.batch_size} must be at least 1 and at most agent.memory={cfg.agent.memory}")
    if cfg.device.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(f"device={cfg.device} but no CUDA device is available; valid here: cpu")


def _output_dir() -> Path:
    if HydraConfig.initialized():
        return Path(HydraConfig.get().runtime.output_dir)
    return Path(tempfile.mkdtemp(prefix="daqn-"))


def pretrain(cfg: DictConfig, qnet: QNetwork, obs_shape: tuple, device: torch.device, out: Path) -> dict[str, str]:
    """Fit (or reuse) the auto-encoder, copy its encoder into `qnet`; return lineage tags for the DQN run.

    An auto-encoder with exactly the same corpus, network, settings and seed is found through
    MLflow (tag `ae_key`) and reused, so sweeps on one tracking server train each one once.
    """
    key = autoencoder.cache_key(cfg)
    reused = tracking.find_finished_run(cfg.tracking, {"stage": "autoencoder", "ae_key": key}) if cfg.autoencoder.reuse else None
    if reused:
        ae = autoencoder.load(cfg.env.network, obs_shape, tracking.download(cfg.tracking, reused, "autoencoder.pt", out), device)
        run_id = reused
        log.info("reusing auto-encoder of MLflow run %s (ae_key %s)", reused, key)
    else:
        corpus = corpora.load(cfg.pretrain, cfg.env, cfg.seed)
        name = f"ae-{cfg.pretrain.corpus}-seed{cfg.seed}"
        with tracking.start_run(cfg, "autoencoder", name, tags={"ae_key": key}) as run:
            run.log_params(tracking.flatten(OmegaConf.masked_copy(cfg, ["env", "pretrain", "autoencoder", "seed"])))
            ae = autoencoder.fit(cfg.env.network, corpus, cfg.autoencoder, cfg.seed, device, run.log_metrics, cfg.semantics.init)
            torch.save(ae.state_dict(), out / "autoencoder.pt")
            run.log_artifact(out / "autoencoder.pt")
        run_id = run.id
    copied = transfer.copy(ae.encoder, qnet.encoder, cfg.transfer.depth, cfg.transfer.freeze)
    return {"pretrain_run_id": run_id, "pretrain_reused": str(bool(reused)).lower(), "transferred_layers": ",".join(copied)}


def initial_qnetwork(cfg: DictConfig, env) -> QNetwork:
    """The Q-network before any transfer: the same for every method of a seed, so comparisons are paired."""
    torch.manual_seed(cfg.seed)
    qnet = QNetwork(cfg.env.network, env.observation_space.shape, env.action_space.n)
    return initialise(qnet, cfg.semantics.init)


def run(cfg: DictConfig) -> dict:
    validate(cfg)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    device = torch.device(cfg.device)
    out = _output_dir()
    method = tracking.method_name(cfg.pretrain, cfg.transfer)

    env = envs.make(cfg.env)
    qnet = initial_qnetwork(cfg, env).to(device)
    transfer.resolve_depth(cfg.transfer.depth, qnet.encoder)  # reject a bad depth before any work

    lineage = pretrain(cfg, qnet, env.observation_space.shape, device, out) if cfg.pretrain.corpus != "none" else {}

    tags = lineage | {"semantics": semantics.label(cfg.semantics)}
    with tracking.start_run(cfg, "dqn", f"{method}-seed{cfg.seed}", tags=tags) as run:
        run.log_params(tracking.flatten(cfg) | {"overrides": " ".join(tracking.hydra_overrides())})
        (out / "config.yaml").write_text(OmegaConf.to_yaml(cfg, resolve=True))
        (out / "overrides.yaml").write_text(OmegaConf.to_yaml(tracking.hydra_overrides()))
        run.log_artifact(out / "config.yaml")
        run.log_artifact(out / "overrides.yaml")

        state = loop.init_state(qnet, env, cfg.agent, cfg.semantics, cfg.seed)
        evaluator = evaluate.for_env(cfg)
        if cfg.env.name == "rps":  # what the agent sees, for a reviewer to look at
            run.log_artifact(images.save_png(images.contact_sheet(envs.image_set(cfg.env)), out / "contact_sheet.png"))

        def checkpoint(s: loop.TrainState) -> None:
            torch.save(s.state_dict(), out / "checkpoint.pt")

        loop.train(
            state, env, cfg.agent, cfg.semantics, cfg.train.steps, evaluator, run.log_metrics,
            eval_every=cfg.eval.every, log_every=cfg.train.log_every, seed=cfg.seed,
            checkpoint=checkpoint, checkpoint_every=cfg.train.checkpoint_every,
        )
        for path in evaluator.artifacts(qnet, out):
            run.log_artifact(path)
        evaluator.close()
        env.close()
        run.log_artifact(save_policy(qnet, cfg.env.network, out / "qnetwork.pt"))
        run.log_artifact(out / "checkpoint.pt")

    step, final = state.history[-1]
    uri = tracking.tracking_uri(cfg.tracking.uri)
    print(
        f"\n{method} seed {cfg.seed} on {cfg.env.name}: "
        + ", ".join(f"{k}={v:.4g}" for k, v in final.items()) + f" at DQN step {step}\n"
        f"MLflow run {run.id} in experiment {cfg.tracking.experiment}\n"
        f"Open it with: mlflow ui --backend-store-uri {uri}\n",
        flush=True,
    )
    return {"run_id": run.id, "method": method, "step": step, **final}
