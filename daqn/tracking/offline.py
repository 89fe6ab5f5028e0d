"""What a run logs while its MLflow store does not answer, kept on local disk, and its upload later.

A run whose store stops answering mid-way (a tracking server gone, a database locked for good)
does not stop or wait: `runs.Run` writes from then on into a journal folder (`run.json`,
`params.json`, `tags.json`, `metrics.jsonl`, `artifacts/`) and the job ends with a message naming it.
`python -m daqn.commands.upload FOLDER` sends the journal to the same run once the store answers again:
points the store already holds are skipped, so an upload that is cut off can simply be repeated.

A journal is data, never instructions: it may have been cut short by the crash it records, or
planted in a shared folder. `Journal.check_intact` refuses, before anything is sent, one that holds a
link (it would send the file it points to) or a record, params or tags that are not what a
journal writes; a metrics file cut mid-line (what a crash or a full disk leaves) is read up to
that line, and said so; a checkpoint its manifest does not vouch for is not sent.

A journal is bound to the run it began in: the process that holds the run draws a secret key, writes it into the
journal, and gives the run only the key's SHA-256 (tag `journal_keys`, one per process that held it). The upload
sends a journal only to a run whose tag holds its key's digest, so a journal written by hand into a folder, naming a
run of the store, is refused whatever else it says.
"""

import hashlib
import json
import logging
import secrets
import shutil
from pathlib import Path

import numpy as np
from mlflow.entities import Metric

from daqn.paths import file_sha256
from daqn.tracking import manifest

log = logging.getLogger(__name__)

RUN_FILE, PARAMS_FILE, TAGS_FILE, METRICS_FILE, ARTIFACTS = "run.json", "params.json", "tags.json", "metrics.jsonl", "artifacts"
RECEIPT = "uploaded.json"  # written once a journal is whole in its run: a repeated upload then sends nothing
KEYS_TAG = "journal_keys"  # the run's tag: the digests of the keys of the journals it may take, space-separated
KEPT_KEYS = 50  # the most recent processes' keys a run keeps (a tag holds at most 8,000 characters)


def new_key() -> str:
    """A process's secret for the journal of the run it holds: never printed, never stored but in that journal."""
    return secrets.token_hex(16)


def digest(key: str) -> str:
    return hashlib.sha256(key.encode()).hexdigest()


def keys_with(tags: dict[str, str], key: str) -> str:
    """The run's `journal_keys` tag with `key`'s digest added (the oldest dropped past KEPT_KEYS)."""
    return " ".join([*tags.get(KEYS_TAG, "").split(), digest(key)][-KEPT_KEYS:])


class DamagedJournal(ValueError):
    """A journal that is not what Journal writes (a planted link or file, a damaged record): nothing of it was sent."""


STATUSES = (None, "FINISHED", "FAILED", "KILLED")


class Journal:
    """The local stand-in for one run's store: append-only metrics, params, artifacts and the final status."""

    def __init__(self, folder: Path):
        self.folder = folder

    @classmethod
    def start(cls, folder: Path, run_id: str, tracking_uri: str, error: str, key: str) -> "Journal":
        """A journal for `run_id`, bound to it by `key` (the holding process's: its digest is in the run's tags)."""
        folder.mkdir(parents=True, exist_ok=True)
        journal = cls(folder)
        journal._write_run({"run_id": run_id, "tracking_uri": tracking_uri, "error": error, "status": None, "key": key})
        return journal

    def bound_to(self, tags: dict[str, str]) -> bool:
        """Whether this journal was written by a process that held the run whose tags are `tags`."""
        key = self.record.get("key")
        return isinstance(key, str) and digest(key) in tags.get(KEYS_TAG, "").split()

    def receipt(self) -> str | None:
        """The run id this journal was wholly uploaded to, if it was."""
        try:
            return str(json.loads((self.folder / RECEIPT).read_text())["run_id"])
        except (OSError, ValueError, KeyError, TypeError):
            return None

    def mark_uploaded(self, run_id: str) -> None:
        (self.folder / RECEIPT).write_text(json.dumps({"run_id": run_id}))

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
        if not path.exists():
            return {}
        try:
            values = json.loads(path.read_text())
        except ValueError as error:
            raise DamagedJournal(f"{path} is not JSON ({error})") from error
        if not isinstance(values, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in values.items()):
            raise DamagedJournal(f"{path} is not a map of names to text, as a journal writes")
        return values

    def check_intact(self) -> None:
        """Refuse (DamagedJournal) a journal with a link anywhere in it or a damaged record. Its params,
        tags and metrics are refused as they are read, which the upload does before sending anything."""
        links = sorted(str(p.relative_to(self.folder)) for p in self.folder.rglob("*") if p.is_symlink())
        if links:
            raise DamagedJournal(f"{self.folder} holds links ({', '.join(links[:5])}), which a journal never writes")
        try:
            record = self.record
        except (OSError, ValueError) as error:
            raise DamagedJournal(f"{self.folder / RUN_FILE} is not a journal's record ({error})") from error
        texts = isinstance(record, dict) and all(isinstance(record.get(key), str) for key in ("run_id", "tracking_uri", "key"))
        if not texts or record.get("status") not in STATUSES:
            raise DamagedJournal(f"{self.folder / RUN_FILE} is not a journal's record (run_id, tracking_uri, key, status)")

    def checkpoint_vouched(self) -> bool:
        """Whether the kept checkpoint matches its kept manifest (a crash between the two copies, or a
        planted file, leaves them apart: the store's own checkpoint then stays)."""
        root = self.folder / ARTIFACTS
        try:
            expected = json.loads((root / manifest.MANIFEST).read_text())["sha256"]
        except (OSError, ValueError, KeyError, TypeError):
            return False
        return expected == file_sha256(root / manifest.CHECKPOINT)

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

    def keep(self, name: str, arrays: dict[str, np.ndarray], meta: dict) -> None:
        """What the upload needs to log something the store could not take (the caller's: a model, say):
        arrays (`<name>.npz`, read back without pickle) and JSON values (`<name>.json`)."""
        np.savez(self.folder / f"{name}.npz", **arrays)  # type: ignore[arg-type]  # numpy's stubs take the kwargs for allow_pickle
        (self.folder / f"{name}.json").write_text(json.dumps(meta))

    def kept(self, name: str) -> tuple[dict[str, np.ndarray], dict] | None:
        """What `keep(name, ...)` kept, or None."""
        if not (self.folder / f"{name}.npz").is_file():
            return None
        try:
            meta = json.loads((self.folder / f"{name}.json").read_text())
            with np.load(self.folder / f"{name}.npz", allow_pickle=False) as kept:
                arrays = {key: kept[key] for key in kept.files}
        except (OSError, ValueError) as error:  # allow_pickle=False refuses object arrays
            raise DamagedJournal(f"{self.folder}'s {name} files are not what a journal writes ({error})") from error
        if not isinstance(meta, dict):
            raise DamagedJournal(f"{self.folder / f'{name}.json'} is not a map of values")
        return arrays, meta

    def end(self, status: str) -> None:
        self._write_run(self.record | {"status": status})

    def params(self) -> dict[str, str]:
        return self._read(PARAMS_FILE)

    def tags(self) -> dict[str, str]:
        return self._read(TAGS_FILE)

    def metrics(self) -> list[Metric]:
        """The metric points kept; a last line cut short (the crash, or a full disk) ends them, with a warning."""
        path = self.folder / METRICS_FILE
        if not path.exists():
            return []
        lines = path.read_text().splitlines()
        points = []
        for number, line in enumerate(lines, 1):
            if not line.strip():
                continue
            try:
                point = json.loads(line)
                points.append(Metric(str(point["key"]), float(point["value"]), int(point["timestamp"]), int(point["step"])))
            except (ValueError, KeyError, TypeError) as error:
                if number < len(lines):
                    raise DamagedJournal(f"{path} line {number} is not a metric point ({error})") from error
                log.warning("%s ends in a line cut short (line %d): its points up to there are read", path, number)
        return points

    def artifacts(self) -> list[tuple[Path, str | None]]:
        """Each kept file with the artifact folder it belongs in."""
        root = self.folder / ARTIFACTS
        files = sorted(p for p in root.rglob("*") if p.is_file() and not p.is_symlink()) if root.exists() else []
        return [(p, str(p.parent.relative_to(root)) if p.parent != root else None) for p in files]

    def message(self) -> str:
        record = self.record
        return (
            f"the MLflow store {record['tracking_uri']} stopped answering during run {record['run_id']} "
            f"({record['error'][:300]}); what the store missed is kept in {self.folder}. Once the store answers, "
            f"upload it to the same run with: python -m daqn.commands.upload --tracking-uri {record['tracking_uri']} "
            f"{self.folder}"
        )


def is_journal(folder: Path) -> bool:
    return (folder / RUN_FILE).is_file()
