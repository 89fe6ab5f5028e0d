import io
import logging
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from daqn import terminal
from tests.conftest import ROOT


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_on_a_terminal_progress_is_one_bar_with_rate_and_eta(monkeypatch):
    screen = Terminal()
    monkeypatch.setattr(sys, "stderr", screen)
    with terminal.Progress(400, "DQN training", "steps") as progress:
        for _ in range(400):
            progress.advance()
    shown = screen.getvalue()
    assert "DQN training" in shown and "400/400" in shown and "steps/s" in shown
    assert shown.count("\n") <= 1  # one bar redrawn in place, not a line per update


def test_elsewhere_progress_is_a_log_line_with_rate_and_eta(monkeypatch, caplog):
    monkeypatch.setattr(sys, "stderr", io.StringIO())  # a pipe or a file: no bar
    caplog.set_level(logging.INFO, logger="daqn.terminal")
    clock = iter(range(0, 10_000, 20))  # 20 s between looks at the clock
    monkeypatch.setattr(terminal.time, "monotonic", lambda: next(clock))
    with terminal.Progress(1000, "auto-encoder", "batches", every_seconds=30) as progress:
        for _ in range(1000):
            progress.advance()
    lines = [r.getMessage() for r in caplog.records]
    assert lines[0].startswith("auto-encoder: ") and "batches/s, ETA" in lines[0]
    assert lines[-1].startswith("auto-encoder: 1,000/1,000 batches (100%)") and ", took " in lines[-1]
    assert 1 < len(lines) < 200  # paced by the clock, not one per step


@pytest.mark.integration
def test_every_line_of_a_labelled_job_says_which_job_wrote_it():
    script = (
        "import logging, sys; logging.basicConfig(level=logging.INFO, stream=sys.stdout)\n"
        "from daqn import terminal\n"
        "with terminal.labelled('job #2'):\n"
        "    print('printed'); logging.info('logged'); print('two\\nlines', file=sys.stderr)\n"
        "with terminal.labelled('job #3'):\n"
        "    print('next job')\n"
        "print('the sweep again')\n"
    )
    out = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, check=True)
    assert out.stdout.splitlines() == ["[job #2] printed", "[job #2] INFO:root:logged", "[job #3] next job", "the sweep again"]
    assert out.stderr.splitlines() == ["[job #2] two", "[job #2] lines"]


def test_a_verdict_reads_as_plain_text_on_a_terminal():
    markdown = (
        "**Verdict** on CartPole, `eval/reward`:\n- daqn-all vs dqn: **worse**\n\n_intervals are 95%_  \n<!-- end -->\n\n\n"
        "- [dqn, daqn-all side by side](#/experiments/1/runs/abc/artifacts/videos/x.gif): seed 0; [docs](https://x.org/d)\n"
        "| arm | trials |\n|---|---|\n| dqn | 20 |\n| first_layer_all | 3 |\n"
    )
    text = terminal.plain(markdown)
    assert text == (
        "Verdict on CartPole, eval/reward:\n- daqn-all vs dqn: worse\n\nintervals are 95%\n\n"
        "- dqn, daqn-all side by side: seed 0; docs (https://x.org/d)\n"  # the UI's own addresses mean nothing here
        "arm              trials\n---------------  ------\ndqn              20\nfirst_layer_all  3\n"
    )


@pytest.mark.integration
def test_a_quiet_job_keeps_its_lines_in_its_log_and_shows_its_warnings():
    script = (
        "import logging, sys; logging.basicConfig(level=logging.INFO, stream=sys.stdout)\n"
        "from pathlib import Path\n"
        "from daqn import terminal\n"
        "with terminal.labelled('job #4', quiet_into=Path(sys.argv[1])):\n"
        "    print('printed'); logging.info('logged'); logging.warning('careful')\n"
        "print('the sweep again')\n"
    )
    with tempfile.TemporaryDirectory() as folder:
        job_log = Path(folder) / "run.log"
        out = subprocess.run([sys.executable, "-c", script, str(job_log)], cwd=ROOT, capture_output=True, text=True, check=True)
        kept = job_log.read_text()
    assert out.stdout.splitlines() == ["[job #4] WARNING:root:careful", "the sweep again"]
    assert "printed" in kept


def test_a_sweeps_count_says_how_many_jobs_ended_of_those_launched_and_what_is_left(tmp_path):
    count = terminal.SweepCount(tmp_path)
    assert count.ended(0, "before any sweep") == "before any sweep"  # a folder no sweep counts in
    count.begin()
    count.launching(3)
    first = count.ended(7, "dqn seed 0: eval/reward 200")
    assert first.startswith("[1/3] dqn seed 0: eval/reward 200 · ") and ", ETA " in first
    count.ended(8, "b")
    assert ", ETA " not in count.ended(9, "c") and count.ended(9, "c again").startswith("[3/3] ")  # a job counts once
    count.launching(2)  # a sequential study's next look
    assert count.ended(10, "d").startswith("[4/5] d")
    count.begin()  # the same folder given to a new sweep starts again
    count.launching(1)
    assert count.ended(0, "e").startswith("[1/1] e")


def test_a_sweeps_job_list_is_folded_to_what_varies():
    from hydra_plugins.daqn_study_sweeper._progress import folded

    jobs = [[f"arm={arm}", f"seed={seed}", "sweeps=cartpole_paper"] for arm in ("dqn", "daqn_all") for seed in range(10)]
    assert folded(jobs) == "arm dqn, daqn_all × seed 0–9"
    assert folded([["seed=3", "x=1"], ["seed=1", "x=1"]]) == "seed 1, 3"
    assert folded([["seed=0"]]) == ""
    trials = [
        ["seed=100", f"agent.lr={lr}", f"tune.trial={{number: {n}}}", f"launch.sweep=t{n}"]
        for n, lr in enumerate((0.0029662922147216334, 0.01))
    ]
    assert folded(trials) == "agent.lr 0.00297, 0.01"  # what the sweeper adds to find its study is not shown
