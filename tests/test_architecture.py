"""The layering ARCHITECTURE.md describes, held by the imports themselves."""

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("daqn", "analysis", "hydra_plugins")
# The one import up the table that ARCHITECTURE.md names: a command reads the paper's numbers from the analysis.
UP_THE_TABLE = {("daqn/commands/preexperiment.py", "analysis/paper.py")}


def imports_of(folder: str) -> set[str]:
    """Every daqn, analysis and hydra_plugins module that the modules under `folder` import."""
    return set().union(*(imported_by(path) for path in (ROOT / folder).rglob("*.py")))


def imported_by(path: Path) -> set[str]:
    """The daqn, analysis and hydra_plugins modules (and names from them) one file imports: absolute imports, the
    only kind we use."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            found |= {node.module} | {f"{node.module}.{alias.name}" for alias in node.names}
        elif isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names}
    return {name for name in found if name.split(".")[0] in PACKAGES}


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


def layer_rows() -> list[tuple[str, list[str]]]:
    """ARCHITECTURE.md's table of parts, bottom up: each row's layer and the files and folders its `where` names
    (a bare `x.py` is in the folder named before it; names in parentheses are what a file holds, not files)."""
    text = (ROOT / "ARCHITECTURE.md").read_text()
    table = text.split("## The parts, from the bottom up", 1)[1].split("\n\n")[1]
    rows = []
    for line in table.splitlines()[2:]:
        layer, where = (cell.strip() for cell in line.strip("|").split("|")[:2])
        outside = re.sub(r"\([^()]*(\([^()]*\)[^()]*)*\)", "", where)
        files, folder = [], ""
        for name in re.findall(r"`([^`]+)`", outside):
            if "/" in name:
                folder = name if name.endswith("/") else name.rsplit("/", 1)[0] + "/"
                files.append(name)
            elif name.endswith(".py"):
                files.append(folder + name)
        rows.append((layer, files))
    return rows


def row_of(path: str, rows: list[tuple[str, list[str]]]) -> int | None:
    """The row a file belongs to: the one naming it, or else the one naming the deepest folder it is in."""
    named = [
        (len(f), i) for i, (_, files) in enumerate(rows) for f in files if path == f or (f.endswith("/") and path.startswith(f))
    ]
    return max(named)[1] if named else None


def module_file(name: str) -> str | None:
    """The file an imported name comes from (a module, a package's __init__, or the module a name is defined in)."""
    parts = name.split(".")
    for n in range(len(parts), 0, -1):
        for candidate in (ROOT.joinpath(*parts[:n]).with_suffix(".py"), ROOT.joinpath(*parts[:n], "__init__.py")):
            if candidate.is_file():
                return str(candidate.relative_to(ROOT))
    return None


def test_every_module_has_a_row_of_the_architecture_table_and_imports_only_its_own_and_those_before_it():
    rows = layer_rows()
    assert [layer for layer, _ in rows][:3] == ["basics", "data", "networks"]  # the table was read
    modules = [p for package in PACKAGES for p in (ROOT / package).rglob("*.py")] + [ROOT / "run.py"]
    unplaced = sorted(str(p.relative_to(ROOT)) for p in modules if row_of(str(p.relative_to(ROOT)), rows) is None)
    assert not unplaced, f"ARCHITECTURE.md's table gives no row to {unplaced}"
    upward = []
    for path in modules:
        mine = str(path.relative_to(ROOT))
        for name in imported_by(path):
            theirs = module_file(name)
            if theirs is None or theirs == mine or (mine, theirs) in UP_THE_TABLE:
                continue
            if row_of(theirs, rows) > row_of(mine, rows):
                upward.append(f"{mine} ({rows[row_of(mine, rows)][0]}) imports {theirs} ({rows[row_of(theirs, rows)][0]})")
    assert not upward, "imports up ARCHITECTURE.md's table:\n" + "\n".join(sorted(set(upward)))


def test_the_table_is_read_as_the_layers_it_draws():
    """The check above reads rows as ARCHITECTURE.md means them: a file named in a row, a folder's files, a bare
    name in the folder named before it, a name imported from a module."""
    rows = layer_rows()
    assert row_of("daqn/errors.py", rows) < row_of("daqn/pipeline.py", rows)
    assert row_of("daqn/dqn/loop.py", rows) == row_of("daqn/pretraining.py", rows)
    assert row_of("daqn/envs/rps.py", rows) == row_of("daqn/corpora.py", rows)
    assert row_of(module_file("daqn.dqn.state.TrainState"), rows) == row_of("daqn/dqn/loop.py", rows)
