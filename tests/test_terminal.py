import io
import logging
import subprocess
import sys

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
    markdown = "**Verdict** on CartPole, `eval/reward`:\n- daqn-all vs dqn: **worse**\n\n_intervals are 95%_  \n| a | b |\n"
    text = terminal.plain(markdown)
    assert text == "Verdict on CartPole, eval/reward:\n- daqn-all vs dqn: worse\n\nintervals are 95%\n| a | b |\n"
