"""The layering ARCHITECTURE.md describes, held by the imports themselves."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def imports_of(folder: str) -> set[str]:
    """Every daqn/analysis module that the modules under `folder` import."""
    return set().union(*(imported_by(path) for path in (ROOT / folder).rglob("*.py")))


def imported_by(path: Path) -> set[str]:
    """The daqn/analysis modules (and names from them) one file imports: absolute imports, the only kind we use."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            found |= {node.module} | {f"{node.module}.{alias.name}" for alias in node.names}
        elif isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names}
    return {name for name in found if name.split(".")[0] in ("daqn", "analysis")}


@pytest.mark.parametrize(
    "folder, forbidden",
    [
        # a generic MLflow adapter: the study, the networks and the analysis are its callers' business
        ("daqn/tracking", ("daqn.nets", "daqn.policy", "daqn.study", "daqn.envs", "daqn.dqn", "daqn.pipeline", "analysis")),
        ("daqn/envs", ("daqn.tracking", "daqn.study", "daqn.pipeline")),
        ("daqn/nets", ("daqn.tracking", "daqn.envs", "daqn.dqn", "daqn.data", "daqn.policy")),
        ("daqn/dqn", ("daqn.tracking", "daqn.envs", "daqn.study", "daqn.pipeline")),
        ("daqn/data", ("daqn.tracking", "daqn.nets", "daqn.envs", "daqn.study")),
        ("daqn/study", ("daqn.nets", "daqn.envs", "daqn.dqn", "daqn.pipeline", "analysis")),
        # the sweeper runs a study's batches; what a look concludes is the analysis's, given to it by its config
        ("hydra_plugins", ("daqn.nets", "daqn.envs", "daqn.dqn", "daqn.pipeline", "daqn.policy", "analysis")),
        # the trainer (daqn.pretraining) calls an objective, never the reverse
        ("daqn/objectives", ("daqn.tracking", "daqn.study", "daqn.envs", "daqn.dqn", "daqn.pipeline", "daqn.pretraining")),
        # the analysis reads MLflow: no env, command, training or data code, so a stored param never picks code
        ("analysis", ("daqn.envs", "daqn.commands", "daqn.dqn", "daqn.pipeline", "daqn.data", "daqn.cli")),
    ],
)
def test_a_layer_imports_nothing_above_it(folder, forbidden):
    above = sorted(name for name in imports_of(folder) if name.startswith(forbidden))
    assert not above, f"{folder} imports {above}"


def test_the_package_reaches_the_analysis_only_from_its_commands():
    reaching = {
        str(path.relative_to(ROOT))
        for path in (ROOT / "daqn").rglob("*.py")
        if any(name.startswith("analysis") for name in imported_by(path))
    }
    assert reaching == {"daqn/commands/preexperiment.py"}
