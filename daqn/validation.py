"""Fail before any work on a config that cannot run: each value checked (a type, a range, a choice among names)
where a stage would otherwise fail mid-run, naming the bad value and the valid ones. `validate` runs first in every
job, and in the sweeper for every job of a sweep before the first one starts."""

import torch
from omegaconf import DictConfig

from daqn import config_check, envs, optim, precision, semantics, video
from daqn.corpora import Corpus
from daqn.data import augment
from daqn.dqn import explore
from daqn.dqn import replay as replays
from daqn.envs.plugin import EnvPlugin
from daqn.errors import ConfigError, boolean, non_negative_int, number_in, positive_int, positive_number
from daqn.objectives import Objective
from daqn.tracking import store


def validate(cfg: DictConfig, reference: DictConfig | None = None) -> tuple[EnvPlugin, Corpus, Objective]:
    """Fail before any work on a config that cannot run, naming the valid choices; return the env's
    plug-in, the corpus and the objective. `reference`: the config the same group choices compose to
    (daqn.config_check), inside a Hydra job its own."""
    config_check.check_against_reference(cfg, reference if reference is not None else config_check.reference())
    plugin = envs.plugin(cfg.env)
    envs.check_id(cfg.env.id)
    plugin.settle()
    store.check_experiment_name(cfg.tracking.experiment)
    corpus, objective = Corpus.of(cfg.pretrain), Objective.of(cfg.pretrain.objective)
    corpus.check_offered(plugin)
    plugin.check_settings(cfg.eval)
    semantics.check_semantics(cfg.semantics)
    precision.check_precision(cfg.precision)
    replays.storage_for(cfg.replay_storage, torch.device("cpu"))  # refuses an unknown choice before any work
    non_negative_int(cfg.seed, "seed")
    if cfg.threads is not None:
        positive_int(cfg.threads, "threads")
    boolean(cfg.resume, "resume")
    boolean(cfg.compile_optimizer, "compile_optimizer")
    if cfg.compile_optimizer:
        optim.check_compiler()
    _check_training(cfg.train, cfg.eval)
    video.check_video(
        cfg.video, cfg.train.steps, cfg.eval.every, plugin.can_film() if cfg.video.record else True, cfg.env.name, envs.filmable
    )
    if cfg.video.record:
        plugin.check_film()
    _check_agent(cfg.agent)
    if corpus.pretrains:
        _check_autoencoder(cfg.autoencoder)
        objective.check_settings()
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
    optim.check_optimizer(agent.optimizer, agent.lr, "agent", agent.get("optimizer_options"))
    explore.check_exploration(agent.exploration)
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
    optim.check_optimizer(ae.optimizer, ae.lr, "autoencoder")
    positive_int(ae.epochs, "autoencoder.epochs")
    positive_int(ae.batch_size, "autoencoder.batch_size")
    number_in(ae.wait_minutes, "autoencoder.wait_minutes", 0.0, 7 * 24 * 60.0)
    augment.check_augment(ae.augment)
