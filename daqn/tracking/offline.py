"""What a run logs while its MLflow store does not answer, kept on local disk, and its upload later.

A run whose store stops answering mid-way (a tracking server gone, a database locked for good)
does not stop or wait: `runs.Run` writes from then on into a journal folder (`run.json`,
`params.json`, `tags.json`, `metrics.jsonl`, `artifacts/`) and the job ends with a message naming it.
`python -m daqn.commands.upload FOLDER` sends the journal to the same run once the store answers again:
points the store already holds are skipped, so an upload that is cut off can simply be repeated.
"""

import json
import shutil
from pathlib import Path

import numpy as np
from mlflow.entities import Metric

RUN_FILE, PARAMS_FILE, TAGS_FILE, METRICS_FILE, ARTIFACTS = "run.json", "params.json", "tags.json", "metrics.jsonl", "artifacts"
POLICY_FILE, POLICY_META = "policy_examples.npz", "policy.json"  # the policy model, logged on upload


class StoreOutage(RuntimeError):
    """A run finished (or stopped) while its store was not answering; its journal holds what the store lacks."""


class Journal:
    """The local stand-in for one run's store: append-only metrics, params, artifacts and the final status."""

    def __init__(self, folder: Path):
        self.folder = folder

    @classmethod
    def start(cls, folder: Path, run_id: str, tracking_uri: str, error: str) -> "Journal":
        folder.mkdir(parents=True, exist_ok=True)
        journal = cls(folder)
        journal._write_run({"run_id": run_id, "tracking_uri": tracking_uri, "error": error, "status": None})
        return journal

    def _write_run(self, record: dict) -> None:
        partial = self.folder / f"{RUN_FILE}.partial"
        partial.write_text(json.dumps(record, indent=1))
        partial.replace(self.folder / RUN_FILE)

    @property
    def record(self) -> dict:
        return json.loads((self.folder / RUN_FILE).read_text())

    def _update(self, name: str, values: dict[str, str]) -> None:
        path = self.folder / name
        kept = json.loads(path.read_text()) if path.exists() else {}
        path.write_text(json.dumps(kept | values, indent=1))

    def _read(self, name: str) -> dict[str, str]:
        path = self.folder / name
        return json.loads(path.read_text()) if path.exists() else {}

    def log_params(self, params: dict[str, str]) -> None:
        self._update(PARAMS_FILE, params)

    def set_tags(self, tags: dict[str, str]) -> None:
        self._update(TAGS_FILE, tags)

    def log_metrics(self, metrics: list[Metric]) -> None:
        with open(self.folder / METRICS_FILE, "a") as lines:
            for m in metrics:
                lines.write(json.dumps({"key": m.key, "value": m.value, "timestamp": m.timestamp, "step": m.step}) + "\n")

    def log_artifact(self, path: Path, folder: str | None) -> None:
        """A copy: the job may overwrite its file (a checkpoint) before the upload."""
        target = self.folder / ARTIFACTS / (folder or "")
        target.mkdir(parents=True, exist_ok=True)
        shutil.copy2(path, target / path.name)

    def keep_policy(self, examples: np.ndarray, action_names: list[str], name: str, step: int) -> None:
        """What the upload needs to log the policy model (beside qnetwork.pt): its examples and names."""
        np.savez(self.folder / POLICY_FILE, examples=examples)
        (self.folder / POLICY_META).write_text(json.dumps({"actions": action_names, "name": name, "step": step}))

    def policy(self) -> tuple[np.ndarray, list[str], str, int] | None:
        if not (self.folder / POLICY_FILE).is_file():
            return None
        meta = json.loads((self.folder / POLICY_META).read_text())
        with np.load(self.folder / POLICY_FILE, allow_pickle=False) as kept:
            return kept["examples"], list(meta["actions"]), str(meta["name"]), int(meta["step"])

    def end(self, status: str) -> None:
        self._write_run(self.record | {"status": status})

    def params(self) -> dict[str, str]:
        return self._read(PARAMS_FILE)

    def tags(self) -> dict[str, str]:
        return self._read(TAGS_FILE)

    def metrics(self) -> list[Metric]:
        path = self.folder / METRICS_FILE
        if not path.exists():
            return []
        points = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
        return [Metric(p["key"], p["value"], p["timestamp"], p["step"]) for p in points]

    def artifacts(self) -> list[tuple[Path, str | None]]:
        """Each kept file with the artifact folder it belongs in."""
        root = self.folder / ARTIFACTS
        files = sorted(p for p in root.rglob("*") if p.is_file()) if root.exists() else []
        return [(p, str(p.parent.relative_to(root)) if p.parent != root else None) for p in files]

    def message(self) -> str:
        record = self.record
        return (
            f"the MLflow store {record['tracking_uri']} stopped answering during run {record['run_id']} "
            f"({record['error'][:300]}); what the store missed is kept in {self.folder}. Once the store answers, "
            f"upload it to the same run with: python -m daqn.commands.upload {self.folder}"
        )


def is_journal(folder: Path) -> bool:
    return (folder / RUN_FILE).is_file()
