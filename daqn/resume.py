"""Finding a command's own earlier run, and continuing it: nothing is lost on a crash, nothing runs twice.

A DQN run is tagged `run_key`, a hash of its resolved config (less where it is tracked, its thread
count and the `resume` switch) and of the data it reads beyond the config (the photo folder's files,
the MNIST file's digest, the image generator's version). Running the same command again finds that
run: a finished one is reported, not repeated; an unfinished one (crashed, killed, preempted)
continues from the `checkpoint.pt` it last uploaded, in the same MLflow run. A changed photo
folder is another run.

It is also tagged `protocol`: the same hash less the seed and the method's own choices (what it
pretrains on, how it transfers, its auto-encoder; in a tuned study's test, its tuned settings) and
less the corpus's data. Runs of one protocol
are the replicates a comparison may pair; the analysis never averages across protocols.
"""

import contextlib
import json
import logging
import tempfile
from pathlib import Path

from mlflow.entities import Run as StoredRun
from mlflow.exceptions import MlflowException
from omegaconf import DictConfig, OmegaConf

from daqn import torchfile
from daqn.corpora import Corpus
from daqn.dqn.state import TrainState
from daqn.envs.plugin import EnvPlugin
from daqn.errors import ConfigError
from daqn.paths import file_sha256, json_digest
from daqn.study import naming
from daqn.study.naming import METHOD_SECTIONS, NOT_IDENTITY
from daqn.tracking import claim, manifest, runs
from daqn.tracking.store import Store

log = logging.getLogger(__name__)

CHECKPOINT, MANIFEST = manifest.CHECKPOINT, manifest.MANIFEST


def identity(cfg: DictConfig, data: dict) -> dict:
    """What a run is: its resolved config, less where it is tracked, how and where it is launched,
    how many threads compute it and whether it resumes; and `data` (data_fingerprint). A run that
    pretrains nothing (plain DQN) is also the same whatever its pretraining settings say: a sweep of
    objectives or auto-encoder settings runs its dqn arm once per seed (the others find it finished)."""
    resolved = OmegaConf.to_container(cfg, resolve=True)
    assert isinstance(resolved, dict)
    kept = {k: v for k, v in resolved.items() if k not in NOT_IDENTITY}
    if not Corpus.of(cfg.pretrain).pretrains:
        kept.pop("autoencoder", None)
        kept["pretrain"] = {k: v for k, v in kept["pretrain"].items() if k != "objective"}
    return kept | {"data": data}


def _digest(value: object) -> str:
    return json_digest(value)


def run_key(cfg: DictConfig, data: dict) -> str:
    """The tag by which the same command finds its own earlier run (one replicate: method, protocol and seed)."""
    return _digest(identity(cfg, data))


def protocol(cfg: DictConfig, data: dict) -> dict:
    """What every method of a comparison must share: the identity less the seed, the method's own
    choices and the pretraining corpus's data (the env's own data stays)."""
    shared = {k: v for k, v in identity(cfg, data).items() if k not in METHOD_SECTIONS}
    if cfg.tune.tested:  # each method at its own tuned values: they are its choice, as its pretraining is
        for key in cfg.tune.space or {}:
            section, _, leaf = key.rpartition(".")
            node = shared
            for part in section.split(".") if section else []:
                node = node.get(part, {})
            node.pop(leaf, None)
    shared["data"] = {k: v for k, v in data.items() if k != "corpus"}
    return shared


def protocol_key(cfg: DictConfig, data: dict) -> str:
    """The `protocol` tag: runs that carry the same one differ only in method and seed."""
    return _digest(protocol(cfg, data))


def data_fingerprint(plugin: EnvPlugin, corpus: Corpus) -> dict:
    """Everything a run reads beyond its config, part of its identity: the env's own data and, when it
    pretrains, its corpus's (`corpus`, which its protocol leaves out)."""
    pretraining = {"corpus": corpus.fingerprint(plugin)} if corpus.pretrains else {}
    return {"env": plugin.env_fingerprint()} | pretraining


def run_tags(key: str) -> dict[str, str]:
    """The tags that find the DQN runs of the config `key` names."""
    return {"stage": "dqn", "run_key": key}


def previous_run(store: Store, resume: bool, key: str) -> StoredRun | None:
    """The newest DQN run of this config, whatever its status, once no other process works on it:
    one that does (the same command started twice, a sweep's duplicate job) is waited for, so a
    live run is never continued, marked or trained twice (None with `resume=false`)."""
    return claim.current(store, run_tags(key), "DQN run") if resume else None


def close_orphan(store: Store, previous: StoredRun) -> None:
    """An unfinished run with no checkpoint to continue from ends KILLED (not RUNNING forever); the job starts anew."""
    store.client.set_terminated(previous.info.run_id, "KILLED")
    log.warning("MLflow run %s stopped before its first checkpoint: marked KILLED; this job starts anew", previous.info.run_id)


def _verified(checkpoint: Path) -> dict | None:
    """The checkpoint's contents if its manifest's checksum matches (or, written before manifests, if it
    loads); None if it is damaged: cut short, emptied or changed."""
    written = checkpoint.with_name(MANIFEST)
    if not checkpoint.is_file():
        return None
    if written.is_file():
        try:
            expected = json.loads(written.read_text())["sha256"]
        except (ValueError, KeyError, TypeError):
            return None
        if file_sha256(checkpoint) != expected:
            return None
    try:
        return torchfile.load(checkpoint, "checkpoint")
    except torchfile.UnreadableFile:
        return None


def checkpoint_of(previous: StoredRun, store: Store, cfg: DictConfig, data: dict, out: Path) -> dict | None:
    """The last checkpoint of an unfinished run, verified against its checksum and checked against the config; None if
    there is none. Two copies may exist: the store's and the one in the run's job folder (tag `job_folder`), written
    whole before each upload. The newer that verifies wins (by its manifest's step): a kill between the local write
    and the upload leaves the folder's newer, or the only one. With neither verifying, the run ends FAILED and the
    error names both and what to do."""
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out, prefix="stored-") as fetched:  # gone once read: it may be GiBs
        return _newest_checkpoint(previous, store, cfg, data, _stored_checkpoint(store, previous.info.run_id, Path(fetched)))


def _newest_checkpoint(previous: StoredRun, store: Store, cfg: DictConfig, data: dict, stored: Path | None) -> dict | None:
    run_id = previous.info.run_id
    folder = previous.data.tags.get("job_folder")
    copies = {"the store": stored}
    if folder and (Path(folder) / CHECKPOINT).is_file():
        copies[f"its job folder {folder}"] = Path(folder) / CHECKPOINT
    found = {where: path for where, path in copies.items() if path is not None}
    if not found:
        log.warning("MLflow run %s has no checkpoint to resume from; starting a new run", run_id)
        return None
    verified = {where: saved for where, path in found.items() if (saved := _verified(path)) is not None}
    if not verified:
        store.client.set_tag(run_id, "unresumable", "its checkpoint is damaged")
        store.client.set_terminated(run_id, "FAILED")
        raise ConfigError(
            f"the checkpoint of MLflow run {run_id} is damaged (checksum or contents) in {' and in '.join(found)}"
            "; the run is marked FAILED: run the same command again to start it anew"
        )
    where = max(verified, key=lambda w: (manifest.step_of(found[w].with_name(MANIFEST)), w == "the store"))
    saved = verified[where]
    if where != "the store":
        state = "older" if "the store" in verified else "damaged" if "the store" in found else "missing"
        log.warning("resuming MLflow run %s from the checkpoint in %s (the store's is %s)", run_id, where, state)
    current = identity(cfg, data)
    differing = sorted(k for k in set(saved["config"]) | set(current) if saved["config"].get(k) != current.get(k))
    if differing:
        raise ConfigError(f"the checkpoint of MLflow run {run_id} differs from the config in: {', '.join(differing)}")
    return saved


def _stored_checkpoint(store: Store, run_id: str, folder: Path) -> Path | None:
    """The store's checkpoint of `run_id` with its manifest, fetched into `folder` (never over the job folder's pair,
    which may be the newer); None if the run uploaded none."""
    try:
        path = store.download(run_id, CHECKPOINT, folder)
    except (MlflowException, OSError):
        return None
    with contextlib.suppress(MlflowException, OSError):  # none: a checkpoint from before manifests, verified by loading it
        store.download(run_id, MANIFEST, path.parent)
    return path


def save_checkpoint(state: TrainState, cfg: DictConfig, data: dict, out: Path, run: runs.Run) -> None:
    """Written aside, then renamed (a crash mid-write leaves the previous one whole), with its manifest
    (step, checksum); then both uploaded (replacing the last), so that the same command can resume
    the run on any machine that reaches the store.

    Both are whole in the job folder before either is uploaded: a kill between the two uploads leaves
    the store's checkpoint newer than its manifest, and the job folder's pair is then the one that verifies. The run's
    buffered metrics go first: a run resumed from the job folder's copy (killed before its upload) misses none."""
    run.flush()
    partial = out / f"{CHECKPOINT}.partial"
    state_and_config = {"state": state.state_dict(with_replay=cfg.train.checkpoint_replay), "config": identity(cfg, data)}
    torchfile.save(state_and_config, partial, "checkpoint")
    partial.replace(out / CHECKPOINT)
    written = manifest.write(out / CHECKPOINT, state.step)
    run.log_artifact(out / CHECKPOINT)
    run.log_artifact(written)


def already_finished(cfg: DictConfig, previous: StoredRun, method: str) -> dict:
    """The result of the finished run this config describes, reported; the command does not run it again."""
    final = {k: v for k, v in previous.data.metrics.items() if k.startswith("eval/")}
    print(
        f"\n{method} seed {cfg.seed} on {cfg.env.name} already finished as MLflow run {previous.info.run_id} "
        f"in experiment {cfg.tracking.experiment}: "
        + ", ".join(f"{k}={v:.4g}" for k, v in final.items())
        + "\nNot run again; resume=false runs it anew.\n",
        flush=True,
    )
    note = f"already finished as MLflow run {previous.info.run_id}, not run again"
    said = naming.result_line(method, cfg.seed, final, cfg.env.headline_metric, note)
    return {"run_id": previous.info.run_id, "method": method, "step": cfg.train.steps, "already_finished": True, **final,
            "said": said}  # fmt: skip
