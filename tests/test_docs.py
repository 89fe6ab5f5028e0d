"""The documentation cannot go stale: the README's tables are checked against conf/ and the code, and
every command in a block marked `<!-- docs-test -->` runs (`mkdocs build --strict`, in make test, checks
the links)."""

import os
import re
import shlex
import subprocess
import sys

import pytest

from daqn import pipeline
from tests.conftest import CEILING, CONF, ROOT, make_cfg, options

README = ROOT / "README.md"
PAGES = [README, *sorted((ROOT / "docs").glob("*.md"))]
MARK = "<!-- docs-test -->"


def table_after(heading: str) -> list[list[str]]:
    """The cells of the first table below `heading` in the README, its header and rule left out."""
    text = README.read_text()
    rows = []
    for line in text[text.index(heading) :].splitlines()[1:]:
        if line.startswith("|"):
            rows.append([cell.strip() for cell in line.strip("|").split("|")])
        elif rows:
            break
    return rows[2:]


def code_spans(cell: str) -> list[str]:
    return re.findall(r"`([^`]+)`", cell)


def test_the_readmes_config_groups_table_is_conf():
    listed = {code_spans(group)[0]: code_spans(choices) for group, choices, _ in table_after("### Config groups")}
    groups = sorted(d.name for d in CONF.iterdir() if d.is_dir() and d.name != "hydra" and any(d.glob("*.yaml")))
    assert sorted(listed) == groups
    for group, choices in listed.items():
        assert choices == options(group), group


def test_the_readmes_methods_table_is_what_a_job_names():
    rows = table_after("### Methods are derived, never typed")
    assert len(rows) >= 5
    for choice, method in rows:
        overrides = code_spans(choice)[0].split()
        assert pipeline.method_of(make_cfg(*overrides)).name == code_spans(method)[0], overrides


def marked_commands() -> list[tuple[str, str]]:
    """(page, command) for each line of each bash block right after the mark."""
    found = []
    for page in PAGES:
        for block in re.findall(MARK + r"\n```bash\n(.*?)```", page.read_text(), flags=re.S):
            for line in block.splitlines():
                command = line.split(" # ")[0].strip()
                if command:
                    found.append((page.name, command))
    return found


def test_the_docs_mark_commands_to_run():
    assert len(marked_commands()) >= 5  # the mark is found: a renamed mark would leave the test below nothing


@pytest.mark.integration
@pytest.mark.parametrize(("page", "command"), marked_commands(), ids=[c for _, c in marked_commands()])
def test_a_command_the_docs_show_runs(page, command, tmp_path):
    words = shlex.split(command)
    assert words[0] == "python", f"{page}: {command}"
    env = os.environ | {"MLFLOW_TRACKING_URI": f"sqlite:///{tmp_path / 'mlflow.db'}"}
    done = subprocess.run([sys.executable, *words[1:]], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=CEILING)  # fmt: skip
    assert done.returncode == 0, f"{page}: {command}\n{done.stderr[-2000:]}"
    assert done.stdout.strip()
