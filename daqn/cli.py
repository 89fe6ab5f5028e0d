"""How every DAQN command starts, and the list of them that `python run.py --help` prints.

Two styles, one per kind of tool:
- experiment tools read the experiment config (conf/) and take the same Hydra overrides as
  run.py: they are Hydra apps made by `hydra_app` (run.py, preexperiment, probe, sheet);
- tools that read no experiment config (the camera, the analysis) use argparse.
A config error in a single run prints one line (`error: ...`) and exits with status 2, a store
that stopped answering mid-run (the work is kept locally) with status 3; in a multirun either
fails that job only, and the sweep's parent run records it.
"""

import importlib
import os
import re
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import hydra
import yaml
from hydra import compose, initialize_config_dir
from hydra.core.config_store import ConfigStore
from hydra.core.hydra_config import HydraConfig
from hydra.core.plugins import Plugins
from hydra.errors import HydraException, OverrideParseException
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from daqn import config_check, envs, paths, signals, terminal
from daqn.errors import ConfigError, StoreFault, StoreOutage, UnwritableFile
from daqn.tracking import credentials

COMMANDS = (
    ("python run.py [group=option ...] [key=value ...]", "one run (defaults: CartPole, daqn-all, seed 0)"),
    ("python run.py ... -m seed=0,1,2", "a sweep: every combination, under one MLflow parent run"),
    ("python run.py sweeps=NAME -m", "a study from sweeps/ (listed below)"),
    ("python run.py preset=rps_small ...", "the RPS protocol cut to fit a 2-core CPU"),
    (
        "python run.py env=minatar env.game=seaquest ...",
        f"MinAtar's {len(envs.MINATAR_GAMES)} games ({', '.join(envs.MINATAR_GAMES)})",
    ),
    ("python run.py env=gym env.id=Acrobot-v1 ...", "any gymnasium env with discrete actions (or module:EnvId, your own)"),
    ("python run.py env=atari env.game=pong ...", "any ALE game, Breakout's preprocessing (evaluation=mnih: Mnih 2015's test)"),
    ("python -m daqn.commands.preexperiment [overrides]", "RPS pre-experiment: paper Table I's networks as classifiers"),
    ("python -m daqn.commands.probe [overrides]", "what each pretraining corpus gives the RPS encoder, without DQN"),
    ("python -m daqn.commands.sheet [overrides]", "a contact sheet of the RPS image set"),
    ("python -m daqn.commands.random_play [overrides]", "a random policy scored by the env's own evaluator"),
    ("python -m daqn.camera capture|play ...", "the robot's camera: take labelled photos, play live"),
    ("python -m daqn.commands.upload FOLDER", "send a run kept locally while its MLflow store was down"),
    ("python -m analysis.report --experiment NAME [--parent RUN_ID]", "the verdict, figures and tables from MLflow"),
    ("python -m analysis.games --experiment NAME --parent RUN_ID", "a multi-game study (MinAtar): per game and across games"),
    ("python -m analysis.classifier", "the pre-experiment table from MLflow"),
    ("mlflow ui --backend-store-uri sqlite:///mlruns/mlflow.db", "browse the runs"),
)
HELP_FOOTER = (
    "Print the resolved config with --cfg job; the defaults tree with --info defaults. Powered by Hydra (https://hydra.cc)."
)
COMMAND_FOOTER = "Print its resolved settings with --cfg job; python run.py --help lists the config groups and commands."
MULTIRUN_FLAGS = ("-m", "--multirun")
# Hydra's launcher plug-ins, their config schemas and the project extra that installs each; each
# is registered again with LAUNCH's fields taken from the job's launch.* (conf/config.yaml).
LAUNCHERS = {
    "joblib": ("hydra_plugins.hydra_joblib_launcher.config:JobLibLauncherConf", None),
    "ray": ("hydra_plugins.hydra_ray_launcher._config:RayLauncherConf", "ray"),
    "submitit_local": ("hydra_plugins.hydra_submitit_launcher.config:LocalQueueConf", "slurm"),
    "submitit_slurm": ("hydra_plugins.hydra_submitit_launcher.config:SlurmQueueConf", "slurm"),
}
_SUBMITIT = {
    "cpus_per_task": "${launch.cpus}",
    "gpus_per_node": "${launch.gpus}",
    "mem_gb": "${launch.mem_gb}",
    "timeout_min": "${launch.timeout_min}",
}
LAUNCH: dict[str, dict[str, Any]] = {
    "joblib": {"n_jobs": "${launch.parallel}"},
    # A task whose worker dies is retried by Ray (its default) and resumes from its checkpoint.
    # object_store_memory: None, else the plug-in sets one, which Ray refuses when joining a running cluster.
    "ray": {
        "ray": {
            "init": {"address": None, "object_store_memory": None},
            "remote": {
                "num_cpus": "${launch.cpus}",
                "num_gpus": "${launch.gpus}",
                "memory": "${daqn_gib_to_bytes:${launch.mem_gb}}",
            },
        }
    },
    "submitit_local": _SUBMITIT,
    # A job that hits its time limit or is preempted is requeued (up to 3 times) and resumes.
    "submitit_slurm": _SUBMITIT | {"array_parallelism": "${launch.parallel}", "max_num_timeout": 3},
}


def usage() -> str:
    width = max(len(command) for command, _ in COMMANDS)
    lines = ["== DAQN: Deep Auto-encoder and Q-Network (Kimura, 2018) ==", "Commands:"]
    lines += [f"  {command.ljust(width)}  {what}" for command, what in COMMANDS]
    lines += [f"Sweeps (sweeps=NAME -m): {', '.join(sorted(p.stem for p in paths.SWEEPS.glob('*.yaml')))}"]
    lines += [
        "Groups and options are chosen as group=option (no `+` needed); values as key=value.",
        "Runs go to MLflow: tracking.uri=..., else the MLFLOW_TRACKING_URI variable, else sqlite:///<project>/mlruns/mlflow.db.",
    ]
    return "\n".join(lines) + "\n"


def config_groups() -> str:
    """Each of conf/'s groups with its options, read from the folder: Hydra's own listing composes every group
    (most of a second), which `--help` does without."""
    groups = sorted(d for d in paths.CONF.iterdir() if d.is_dir() and d.name != "hydra" and any(d.glob("*.yaml")))
    return "\n".join(f"{d.name}: {', '.join(sorted(p.stem for p in d.glob('*.yaml')))}" for d in groups) + "\n"


def whole_help() -> str:
    """run.py's `--help`: the commands, the sweeps, the config groups."""
    return (
        f"{usage()}\n== Configuration groups ==\nCompose your configuration from those groups (group=option)\n\n"
        f"{config_groups()}\n{HELP_FOOTER}"
    )


def answer_help(usage: str | None = None) -> None:
    """`--help` answered before Hydra, torch and MLflow load (seconds on a busy machine): a command's own `usage`,
    or run.py's whole help."""
    if {"--help", "-h"} & set(sys.argv[1:]):
        print(f"{usage.strip()}\n\n{COMMAND_FOOTER}" if usage else whole_help(), flush=True)
        sys.exit(0)


def prepare_configs() -> None:
    """What the configs need before Hydra reads them: the project root (searchpath) and our resolvers."""
    os.environ.setdefault("DAQN_ROOT", str(paths.ROOT))
    # A tracking server that stops answering costs about half a minute, not MLflow's default of
    # minutes of retries (7 retries, 120 s timeouts); set the variables to choose otherwise.
    os.environ.setdefault("MLFLOW_HTTP_REQUEST_MAX_RETRIES", "3")
    os.environ.setdefault("MLFLOW_HTTP_REQUEST_TIMEOUT", "10")
    # MLflow's own bars for its artifact transfers would be a second progress bar in every job's output.
    os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")
    if not OmegaConf.has_resolver("daqn_gib_to_bytes"):
        OmegaConf.register_new_resolver("daqn_gib_to_bytes", lambda gib: int(float(gib) * 2**30))
        OmegaConf.register_new_resolver("daqn_cores", paths.cores)
        OmegaConf.register_new_resolver("daqn_tenth", lambda steps: max(1, int(steps) // 10))
        OmegaConf.register_new_resolver("daqn_minatar_id", envs.minatar_id)
        OmegaConf.register_new_resolver("daqn_atari_id", envs.atari_id)
        OmegaConf.register_new_resolver("daqn_minatar_games", lambda: ",".join(envs.MINATAR_GAMES))  # a sweep's axis
        OmegaConf.register_new_resolver("daqn_sweep_token", paths.new_token, use_cache=True)
    Plugins.instance()  # Hydra's plug-in scan registers the launchers' own configs: ours must come after
    for name, (schema, _) in LAUNCHERS.items():
        module, _, attribute = schema.partition(":")
        try:
            conf = getattr(importlib.import_module(module), attribute)
        except ImportError:
            continue  # not installed: choosing it is refused by `launcher_installed`
        ConfigStore.instance().store(
            group="hydra/launcher", name=name, node=OmegaConf.merge(OmegaConf.structured(conf), LAUNCH[name]), provider="daqn"
        )


def launcher_installed(args: list[str]) -> str | None:
    """Why a chosen `hydra/launcher=NAME` cannot run here (its plug-in is not installed), or None."""
    for arg in args:
        if arg.startswith("hydra/launcher="):
            name = arg.partition("=")[2]
            if name not in LAUNCHERS:
                return f"hydra/launcher={name}; valid: {', '.join(LAUNCHERS)}"
            module, extra = LAUNCHERS[name][0].partition(":")[0], LAUNCHERS[name][1]
            try:
                importlib.import_module(module)
            except ImportError:
                return f"hydra/launcher={name} needs its plug-in: pip install -e '.[{extra}]'"
    return None


def share_cores(cfg: DictConfig) -> None:
    """Jobs of a sweep that run side by side here split the cores, unless `threads` says otherwise:
    torch's default (every core per job) would make them fight over each one."""
    import torch  # here, not on import: `--help` and config errors need no torch

    parallel = cfg.get("launch", {}).get("parallel", 1)
    if cfg.get("threads") is None and parallel > 1:
        torch.set_num_threads(max(1, paths.cores() // parallel))


def stop_with_parent(every: float = 2.0, grace: float = 10.0) -> None:
    """A sweep's job stops (as after a scheduler's SIGTERM: its runs end KILLED, resumable) when the
    process that launched it dies: joblib's workers would otherwise train on, unseen, after a
    `kill -9` of the sweep, and the rerun that adopts the sweep would race them."""
    if any(t.name == "stop-with-parent" for t in threading.enumerate()):
        return  # a worker that runs several jobs watches once
    parent = os.getppid()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(every)
        os.kill(os.getpid(), signal.SIGTERM)  # the job's runs end KILLED
        time.sleep(grace)
        os._exit(128 + signal.SIGTERM)  # and the worker goes, whatever its pool does after the job

    threading.Thread(target=watch, name="stop-with-parent", daemon=True).start()


def as_sweep_job(cfg: DictConfig, task: Callable[[DictConfig], Any]) -> Any:
    """One job of a sweep: its lines labelled `[job #N]`; unless `log.verbose`, all but its warnings and errors in its
    own log (`run.log` in the job's folder) and MLflow, and one line in the terminal as it ends: how far the sweep is,
    what the job found (a task's result says it under `said`), its time and the sweep's ETA."""
    hydra_cfg = HydraConfig.get()
    num, verbose = hydra_cfg.job.num, bool(cfg.get("log", {}).get("verbose", True))
    job_log = Path(hydra_cfg.runtime.output_dir) / f"{hydra_cfg.job.name}.log"
    count, started = terminal.SweepCount(Path(hydra_cfg.sweep.dir)), time.monotonic()
    failed: Exception | None = None
    with terminal.labelled(f"job #{num}", quiet_into=None if verbose else job_log):
        try:
            result = task(cfg)
        except Exception as error:  # said in its line, then raised for the launcher (Ctrl-C and exits stay silent)
            failed = error
    if failed is not None:
        why = str(failed).strip().splitlines()[0] if str(failed).strip() else type(failed).__name__
        print(count.ended(num, f"job #{num} failed: {why}"), flush=True)
        raise failed
    results = result if isinstance(result, list) else [result]
    said = "; ".join(r["said"] for r in results if isinstance(r, dict) and "said" in r) or f"job #{num} done"
    if len(results) > 1:  # a lockstep group's seeds (launch.group), one job
        said = f"{len(results)} seeds in lockstep: {said}"
    print(count.ended(num, f"{said} ({time.monotonic() - started:.1f} s)"), flush=True)
    return result


def run_experiment(cfg: DictConfig) -> Any:
    """run.py's task, one DAQN job (daqn.pipeline): imported when a job runs, so that `--help` and a refused override
    answer without torch and MLflow (seconds)."""
    from daqn import pipeline

    return pipeline.run_job(cfg)


def hydra_app(config_name: str, task: Callable[[DictConfig], Any], usage: str | None = None) -> Callable[[], Any]:
    """A command-line entry point running `task` on the composed `config_name` config; `usage`: its own
    `--help` (without one, run.py's whole help)."""

    @hydra.main(version_base="1.3", config_path=str(paths.CONF), config_name=config_name)
    def main(cfg: DictConfig) -> Any:
        # A scheduler's SIGTERM (preemption) unwinds like Ctrl-C: open runs end KILLED, not RUNNING forever.
        signals.install()  # again: a launcher's worker (joblib, Ray, submitit) starts here
        if HydraConfig.get().mode == RunMode.MULTIRUN:  # parallel jobs share the terminal
            share_cores(cfg)
            stop_with_parent()
            return as_sweep_job(cfg, task)
        try:
            return task(cfg)
        except (ConfigError, StoreOutage, StoreFault, UnwritableFile, FloatingPointError) as error:
            print(f"error: {error}", file=sys.stderr, flush=True)  # a value that is not finite: the run ends FAILED
            sys.exit(2 if isinstance(error, ConfigError) else 1 if isinstance(error, FloatingPointError) else 3)

    def entry() -> Any:
        # Hydra's argparse takes overrides as one positional list, so `a=1 -m seed=0,1` would fail;
        # moving the value-less multirun flag to the front lets users write it anywhere.
        answer_help(usage)
        args = free_form(credentials.moved(sys.argv[1:]))  # a password in a tracking URI: out of what Hydra writes
        refused = launcher_installed(args)
        if refused:
            print(f"error: {refused}", file=sys.stderr, flush=True)
            sys.exit(2)
        sys.argv[1:] = [a for a in args if a in MULTIRUN_FLAGS] + [a for a in args if a not in MULTIRUN_FLAGS]
        signals.install()  # a sweep's launching process too: its parent run ends KILLED
        full_trace = os.environ.get("HYDRA_FULL_ERROR") == "1"
        os.environ["HYDRA_FULL_ERROR"] = "1"  # Hydra then raises its config errors here instead of printing them
        try:
            return main()
        except KeyboardInterrupt:  # Ctrl-C: the runs ended KILLED on the way out; one line, not Python's traceback
            if full_trace:
                raise
            if not any(a in MULTIRUN_FLAGS for a in sys.argv[1:]):  # a sweep's parent says it, as the process exits
                print("stopped (SIGINT): the run ended KILLED; the same command resumes it", file=sys.stderr, flush=True)
            sys.exit(128 + signal.SIGINT)
        except (HydraException, OmegaConfBaseException, yaml.YAMLError) as error:
            if full_trace:
                raise
            line = yaml_error_line(error) if isinstance(error, yaml.YAMLError) else config_error_line(error)
            print(f"error: {line} (HYDRA_FULL_ERROR=1 for the full trace)", file=sys.stderr, flush=True)
            sys.exit(2)

    return entry


# Free-form maps of settings (the env's own gym.make arguments): a key of theirs needs no Hydra `+`, as none is declared
FREE_FORM = ("env.kwargs.",)


def free_form(args: list[str]) -> list[str]:
    """`env.kwargs.continuous=false` as Hydra's `++env.kwargs.continuous=false` (set it, whether the map has it or not)."""
    return [f"++{a}" if a.startswith(FREE_FORM) else a for a in args]


def yaml_error_line(error: yaml.YAMLError) -> str:
    """A config file YAML cannot read, or asks YAML to build an object (`!!python/...`: configs are data), in one line
    naming the file and the place."""
    problem = getattr(error, "problem", None) or str(error).strip().splitlines()[0]
    mark = getattr(error, "problem_mark", None)
    where = f" ({mark.name}, line {mark.line + 1}, column {mark.column + 1})" if mark is not None else ""
    tagged = "; configs hold values only, never Python tags" if "python/" in str(problem) else ""
    return f"a config file is not plain YAML: {problem}{where}{tagged}"


def config_error_line(error: BaseException) -> str:
    """Hydra's message for a bad override or choice, in one line naming the key and the valid options."""
    if isinstance(error, OverrideParseException):  # the grammar's own words name no override: this line does
        override = str(error.override)
        why = "it ends with a comma" if override.endswith(",") else f"the parser: {str(error).splitlines()[0]}"
        return (
            f"{override}: not an override Hydra can read ({why}); a sweep's values are key=a,b,c, with no space after a "
            "comma and none at the end (or quoted whole: 'key=a, b')"
        )
    text = str(error)
    missing = re.search(r"Could not find '([^']+)/([^']+)'", text)
    if missing:
        group, option = missing.groups()
        options = re.findall(r"^\t(\S+)$", text.split("Config search path")[0], flags=re.MULTILINE)
        suffix = ""
        if group == "pretrain" and options:  # only the corpora the chosen env offers, not every file of the group
            env, offered = env_corpora()
            options, suffix = [o for o in options if o in offered] or options, f" (for env={env})"
        return f"{group}={option}: no such option" + (f"; valid: {', '.join(options)}{suffix}" if options else "")
    unknown = re.search(r"Could not override '([^']+)'", text)
    if unknown:
        key = unknown.group(1)
        near = config_check.nearest(key, known_keys(key))
        # no "+key=..." hint: every value is checked against the config's own keys (config_check), so a new one is refused too
        return f"{key} is not a setting" + (f"; nearest: {', '.join(near)}" if near else "")
    cause = error.__cause__ or error
    return " ".join(str(cause).split("\n")[0:1]) or type(error).__name__


def env_corpora() -> tuple[str, list[str]]:
    """The env the command line chooses (`env=…`, else the default) and the corpora it offers, `none` first."""
    chosen = [a.partition("=")[2] for a in sys.argv[1:] if a.startswith("env=") and "," not in a]
    overrides = [f"env={chosen[-1]}"] if chosen else []
    with initialize_config_dir(config_dir=str(paths.CONF), version_base="1.3"):
        env = compose("config", overrides=overrides).env
    return str(env.name), ["none", *env.corpora]


def known_keys(key: str) -> list[str]:
    """The experiment config's dotted keys in the section of `key` (its defaults), for "nearest" hints."""
    with initialize_config_dir(config_dir=str(paths.CONF), version_base="1.3"):
        config = OmegaConf.to_container(compose("config"), resolve=False)
    section = key.rpartition(".")[0]
    node: Any = config
    for part in section.split(".") if section else []:
        node = node.get(part, {}) if isinstance(node, dict) else {}
    prefix = f"{section}." if section else ""
    return [prefix + k for k in node] if isinstance(node, dict) else []


# On import, not only in `entry`: a launcher's worker (Ray, submitit) unpickles a job's task
# function, thereby imports this module, and composes the job's config with these in place.
prepare_configs()
