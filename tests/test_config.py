import copy
import itertools
import subprocess
import sys

import pytest
from hydra import compose, initialize_config_dir
from hydra.errors import MissingConfigException
from omegaconf import OmegaConf

from daqn import config_check, paths, validation
from daqn.errors import ConfigError
from tests.conftest import CEILING, CONF, ROOT, make_cfg, options

COMBINATIONS = list(itertools.product(options("env"), options("pretrain"), options("transfer")))


@pytest.mark.parametrize("env, pretrain, transfer", COMBINATIONS)
def test_every_combination_composes_and_validates_or_names_valid_corpora(env, pretrain, transfer):
    cfg = make_cfg(f"env={env}", f"pretrain={pretrain}", f"transfer={transfer}")
    assert cfg.env.name == env and cfg.pretrain.corpus == pretrain
    assert cfg.agent and cfg.autoencoder  # specialised by the env choice
    if pretrain == "none" or pretrain in cfg.env.corpora:
        validation.validate(cfg)
    else:
        valid = ", ".join(["none", *cfg.env.corpora])
        with pytest.raises(ConfigError, match=f"pretrain={pretrain} .* env={env}; valid: {valid}"):
            validation.validate(cfg)


def test_cartpole_defaults_follow_the_paper():
    cfg = make_cfg()
    # 12 deg: what gym's CartPole code, which the paper ran, used (the paper's "15" is gym's web page)
    assert (cfg.env.angle_limit_deg, cfg.env.max_episode_steps, cfg.train.steps, cfg.eval.episodes) == (12, 300, 3000, 100)
    assert cfg.semantics.name == "keras_rl" and cfg.semantics.init == "keras" and cfg.semantics.episode_end_update
    assert (cfg.pretrain.corpus, cfg.pretrain.samples, cfg.autoencoder.epochs) == ("all", 10_000, 25)
    assert cfg.agent.exploration.kind == "boltzmann" and cfg.agent.optimizer == "adam" and cfg.agent.double_dqn


def test_unknown_choice_lists_available_options():
    with pytest.raises(MissingConfigException) as error:
        make_cfg("pretrain=imagenet")
    assert all(option in str(error.value) for option in options("pretrain"))


@pytest.mark.parametrize(
    "override, message",
    [
        ("train.steps=0", "train.steps=0; it must be a positive integer"),
        ("train.steps=abc", "train.steps='abc'; it must be a positive integer"),
        ("eval.episodes=0", "eval.episodes=0; it must be a positive integer"),
        ("eval.every=5000", r"eval.every=5000 is more than train.steps=3000: .*set eval.every to at most 3000"),
        ("device=cuda:3", "valid here: cpu"),
        ("semantics.sampling=prioritised", "semantics.sampling='prioritised'; valid: keras_rl, uniform"),
        ("semantics.init=orthogonal", "semantics.init='orthogonal'; valid: keras, torch"),
        ("agent.batch_size=0", "agent.batch_size=0; it must be a positive integer"),
        ("agent.memory=16", "at most agent.memory=16"),
        ("agent.gamma=2", "agent.gamma=2; it must be a number from 0.0 to 1.0"),
        ("agent.optimizer=adamw", "agent.optimizer='adamw'; valid: adam, sgd, rmsprop"),
        ("agent.lr=-1", "agent.lr=-1; it must be a positive, finite number"),
        ("agent.lr=inf", "agent.lr=inf; it must be a positive, finite number"),
        ("agent.exploration.kind=softmax", "agent.exploration.kind='softmax'; valid: boltzmann, eps_greedy"),
        ("autoencoder.optimizer=lbfgs", "autoencoder.optimizer='lbfgs'; valid: adam, sgd, rmsprop"),
        ("env.plugin=daqn.envs.cartpole.Nope", "env.plugin='daqn.envs.cartpole.Nope' cannot be loaded"),
        ("pretrain.objective=vae", r"pretrain.objective='vae' replaces .* with objective=vae \(a config group; valid: ae"),
        ("env.id=CartPol-v1", r"env.id='CartPol-v1' is not a registered gymnasium id .*did you mean CartPole-v1"),
        (f"env.id={'x' * 10000}", r"^env.id='x{70,}…' \(10,000 characters\) is not a registered gymnasium id"),
        (f"tracking.experiment={'x' * 10000}", r"^tracking.experiment='x{70,}…' \(10,000 characters\) is longer than MLflow"),
    ],
    ids=lambda value: str(value)[:50],  # a 10,000-character override is no test name
)
def test_bad_values_are_rejected_before_work(override, message):
    with pytest.raises(ConfigError, match=message):
        validation.validate(make_cfg(override))


SWEEPS = sorted(p.stem for p in (ROOT / "sweeps").glob("*.yaml"))


def compose_sweep(name: str):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose(config_name="config", overrides=[f"sweeps={name}"], return_hydra_config=True)


@pytest.mark.parametrize("name", SWEEPS)
def test_every_sweep_file_composes_into_a_valid_sweep(name):
    cfg = compose_sweep(name)
    params = cfg.hydra.sweeper.params
    assert params and "seed" in params  # every study is repeated over seeds
    assert cfg.hydra.launcher._target_.endswith("JoblibLauncher")
    # what the sweep file asks of the launcher reaches it (the base config's defaults do not win)
    assert cfg.hydra.launcher.n_jobs == OmegaConf.load(paths.SWEEPS / f"{name}.yaml").launch.parallel
    for arm in str(params.get("arm", "")).split(","):  # every arm it names exists and validates on its env
        if arm:
            with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
                job = compose(config_name="config", overrides=[f"sweeps={name}", f"arm={arm}"])
            validation.validate(job)


@pytest.mark.integration
def test_sweeps_run_from_any_folder_and_a_wrong_name_is_refused(tmp_path):
    run = [sys.executable, str(ROOT / "run.py")]
    done = subprocess.run(
        [*run, "sweeps=cartpole_paper", "--cfg", "job"], cwd=tmp_path, capture_output=True, text=True, timeout=CEILING
    )
    assert done.returncode == 0, done.stderr
    assert "threads: 1" in done.stdout and "sweeps:" not in done.stdout  # the sweep file applied, not a stray value
    wrong = subprocess.run(
        [*run, "sweeps=cartpole_papr", "--cfg", "job"], cwd=tmp_path, capture_output=True, text=True, timeout=CEILING
    )
    assert wrong.returncode != 0 and "cartpole_papr" in wrong.stderr and "cartpole_paper" in wrong.stderr


def test_optional_bundles_need_no_plus():
    cfg = make_cfg("preset=rps_small", "arm=first_layer_background")
    assert (cfg.env.name, cfg.env.image_size, cfg.pretrain.corpus, cfg.transfer.depth) == ("rps", 64, "background", 1)
    assert make_cfg().get("preset") is None and make_cfg().get("sweeps") is None


def _knobs(cfg) -> dict:
    """Every numeric and boolean key of a composed config (Hydra's own settings aside), with its value."""
    flat = {}

    def walk(node, prefix):
        for key, value in node.items():
            name = f"{prefix}{key}"
            if isinstance(value, dict):
                walk(value, f"{name}.")
            elif isinstance(value, (bool, int, float)):
                flat[name] = value

    walk(OmegaConf.to_container(cfg, resolve=True), "")
    return flat


@pytest.mark.parametrize("env", options("env"))
def test_every_numeric_and_boolean_knob_refuses_a_bad_value_before_any_work(env):
    reference = make_cfg(f"env={env}")
    knobs = _knobs(reference)
    assert len(knobs) >= 40 and {"seed", "resume", "agent.lr", "train.checkpoint_every"} <= set(knobs)  # the whole config
    for key, value in knobs.items():
        bad = "maybe" if isinstance(value, bool) else -1
        cfg = copy.deepcopy(reference)  # `key=bad` as Hydra would set it (-1 an int, maybe a string), without composing again
        OmegaConf.update(cfg, key, bad)
        with pytest.raises(ConfigError, match=rf"^{key}=.*; it must"):
            validation.validate(cfg, reference)
    for key in ("threads", "agent.grad_clip"):  # null by default: no type to hold them to, their own rules
        with pytest.raises(ConfigError, match=rf"^{key}=-1"):
            validation.validate(make_cfg(f"env={env}", f"{key}=-1"), reference)
    with pytest.raises(ConfigError, match="^foo is not a setting"):
        validation.validate(make_cfg(f"env={env}", "+foo=1"), reference)


@pytest.mark.integration
def test_hydras_own_config_errors_are_one_line_with_status_2():
    offered = {"none", *make_cfg("env=cartpole").env.corpora}  # an option list shows only what the env accepts
    cartpole_corpora = [o for o in options("pretrain") if o in offered]
    for args, line in [
        (["agent.lrr=0.1"], "error: agent.lrr is not a setting; nearest: agent.lr"),
        (["agent.learning_rate=0.01"], "error: agent.learning_rate is not a setting; nearest: agent.lr"),  # its words' initials
        (["env=foo"], f"error: env=foo: no such option; valid: {', '.join(options('env'))}"),
        (["seed=abc"], "error: seed='abc'; it must be a number"),
        (
            ["pretrain=backgroud"],
            f"error: pretrain=backgroud: no such option; valid: {', '.join(cartpole_corpora)} (for env=cartpole)",
        ),
        (["-m", "seed=0,1,"], "error: seed=0,1,: not an override Hydra can read (it ends with a comma)"),
        (["-m", "pretrain=none,", "all"], "error: pretrain=none,: not an override Hydra can read (it ends with a comma)"),
    ]:
        out = subprocess.run([sys.executable, "run.py", *args], cwd=ROOT, capture_output=True, text=True, timeout=CEILING)
        assert out.returncode == 2 and out.stderr.strip().startswith(line) and "\n" not in out.stderr.strip(), out.stderr


def test_rps_explores_as_keras_rls_default_agent_and_keeps_the_annealed_schedule_as_an_option():
    default = make_cfg("env=rps").agent
    assert (default.exploration.eps_start, default.exploration.eps_end, default.warmup) == (0.1, 0.1, 1000)
    annealed = make_cfg("preset=rps_small", "exploration=annealed")
    steps = annealed.train.steps
    assert (annealed.agent.exploration.eps_start, annealed.agent.warmup) == (1.0, 100)
    assert annealed.agent.exploration.eps_steps == steps // 10  # 10% of whatever the protocol's steps are


def test_a_value_in_a_message_is_escaped_and_cut():
    from daqn.errors import shown

    assert shown("a\nforged line") == "'a\\nforged line'" and "\n" not in shown("a\nforged line")
    long = shown("y" * 10000)
    assert len(long) < 110 and long.endswith("…' (10,000 characters)")


def test_mlflows_database_errors_are_held_to_one_line(caplog):
    """MLflow logs each database error it catches at ERROR with its traceback and SQL before raising it."""
    import logging

    from daqn.tracking import store  # noqa: F401  (installs the filter)

    try:
        raise RuntimeError("(sqlite3.OperationalError) database is locked\n[SQL: SELECT runs.run_uuid FROM runs]")
    except RuntimeError:
        with caplog.at_level(logging.ERROR, "mlflow.store.db.utils"):
            logging.getLogger("mlflow.store.db.utils").exception("SQLAlchemy database error. The following exception is caught.")
    (record,) = caplog.records
    assert caplog.text.count("\n") == 1 and record.exc_info is None
    assert record.getMessage() == (
        "SQLAlchemy database error. The following exception is caught: (sqlite3.OperationalError) database is locked"
    )


def test_a_store_locked_by_another_process_is_named_so_not_damaged(migrated_store_file, tmp_path):
    import sqlite3

    from daqn.errors import StoreFault
    from daqn.tracking.store import Store
    from tests.conftest import copy_of

    database = copy_of(migrated_store_file, tmp_path)
    holder = sqlite3.connect(database, isolation_level=None)
    holder.execute("BEGIN EXCLUSIVE")  # as another process's long write holds it
    try:
        with pytest.raises(StoreFault, match=r"is locked by another process \(database is locked\): wait for it"):
            Store.open(make_cfg(f"tracking.uri=sqlite:///{database}", "tracking.experiment=locked").tracking)
    finally:
        holder.close()


@pytest.mark.integration
def test_a_config_file_with_a_python_tag_is_one_line_and_nothing_runs(tmp_path):
    (tmp_path / "sweeps").mkdir()
    (tmp_path / "sweeps" / "planted.yaml").write_text(
        f'# @package _global_\nseed: !!python/object/apply:os.system ["touch {tmp_path / "ran"}"]\n'
    )
    done = subprocess.run([sys.executable, str(ROOT / "run.py"), "-cd", str(tmp_path), "sweeps=planted", "-m"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=CEILING)  # fmt: skip
    assert done.returncode == 2 and done.stderr.count("\n") == 1, done.stderr[-3000:]
    assert (
        "not plain YAML: could not determine a constructor for the tag" in done.stderr and "planted.yaml, line 2" in done.stderr
    )
    assert not (tmp_path / "ran").exists()


def test_a_mistyped_key_gets_the_setting_it_most_likely_meant_and_no_unrelated_one():
    keys = ["agent.lr", "agent.gamma", "agent.memory", "agent.batch_size", "train.steps", "train.log_every"]
    assert config_check.nearest("agent.lrr", keys) == ["agent.lr"]  # a spelling
    assert config_check.nearest("agent.learning_rate", keys) == ["agent.lr"]  # what its words abbreviate
    assert config_check.nearest("train.step", keys) == ["train.steps"]
    assert config_check.nearest("agetn.lr", keys) == ["agent.lr"]  # a mistyped section
    assert config_check.nearest("agent.foo", keys) == []  # nothing is better than the section's every key
