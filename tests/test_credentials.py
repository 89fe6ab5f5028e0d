"""A password in a tracking URI goes where MLflow reads credentials, and nowhere a person or a file would see it."""

import os
import sys

import pytest

from daqn.tracking import credentials, store
from tests import warm
from tests.conftest import CEILING, ROOT, free_port

PASSWORD = "S3CRET-p@ss"  # an @ of its own, as URL-encoded in a URI
TYPED = "http://alice:S3CRET-p%40ss@127.0.0.1:5000/prefix"


def test_a_uri_s_user_info_moves_into_mlflows_credential_variables_and_out_of_the_uri():
    environ: dict[str, str] = {}
    assert credentials.taken(TYPED, environ) == "http://127.0.0.1:5000/prefix"
    assert environ == {credentials.USERNAME: "alice", credentials.PASSWORD: PASSWORD}
    assert credentials.shown(TYPED) == "http://***@127.0.0.1:5000/prefix"
    for plain in ("http://127.0.0.1:5000", "sqlite:////tmp/a@b/mlflow.db", "postgresql://db/test", "not a uri"):
        assert credentials.taken(plain, environ) == plain and credentials.shown(plain) == plain


def test_a_command_s_uri_overrides_and_mlflow_tracking_uri_are_written_plain_before_hydra_reads_them():
    environ = {"MLFLOW_TRACKING_URI": "https://bob:hunter2@team.example:443"}
    args = ["env=rps", f"tracking.uri={TYPED}", f"++tracking.uri={TYPED}", "-m", "seed=0,1"]
    moved = credentials.moved(args, environ)
    assert moved == ["env=rps", "tracking.uri=http://127.0.0.1:5000/prefix", "++tracking.uri=http://127.0.0.1:5000/prefix",
                     "-m", "seed=0,1"]  # fmt: skip
    assert environ["MLFLOW_TRACKING_URI"] == "https://team.example:443" and environ[credentials.PASSWORD] == PASSWORD
    assert credentials.basic_auth(environ)["Authorization"].startswith("Basic ")
    assert credentials.basic_auth({}) == {}


def test_the_store_s_uri_never_holds_the_password_whichever_way_it_came(monkeypatch):
    for variable in (credentials.USERNAME, credentials.PASSWORD):
        monkeypatch.delenv(variable, raising=False)
    assert store.tracking_uri(TYPED) == "http://127.0.0.1:5000/prefix" and os.environ[credentials.PASSWORD] == PASSWORD
    monkeypatch.setenv("MLFLOW_TRACKING_URI", TYPED)
    assert store.tracking_uri(None) == "http://127.0.0.1:5000/prefix"


@pytest.mark.integration
@pytest.mark.parametrize("given", ["override", "environment"])
def test_a_server_that_does_not_answer_is_one_line_without_the_password(given):
    dead = f"http://alice:S3CRET-p%40ss@127.0.0.1:{free_port()}"
    args = [f"tracking.uri={dead}", "tracking=server"] if given == "override" else ["tracking=local"]
    env = os.environ | ({"MLFLOW_TRACKING_URI": dead} if given == "environment" else {})
    job = warm.run([sys.executable, "run.py", "pretrain=none", *args], cwd=ROOT, capture_output=True, text=True,
                   timeout=CEILING, env=env)  # fmt: skip
    assert job.returncode == 2 and job.stderr.count("\n") == 1, job.stderr[-3000:]
    assert "does not answer" in job.stderr and "127.0.0.1" in job.stderr
    assert "S3CRET" not in job.stdout + job.stderr and "alice" not in job.stdout + job.stderr
