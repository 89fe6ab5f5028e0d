"""Send what runs kept locally while their MLflow store did not answer: `python -m daqn.commands.upload FOLDER ...`.

A FOLDER is a journal (`mlflow-offline-<run id>`, named by the job's closing message) or any
folder above some, such as a job's output folder or a whole sweep's. Journals are data: each is
checked whole before anything of it is sent, and goes only to the store you name (--tracking-uri)
or to your own.
"""

import argparse
import sys
from pathlib import Path


def options() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m daqn.commands.upload", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("folders", nargs="+", type=Path, help="journal folders, or folders holding them")
    parser.add_argument(
        "--tracking-uri",
        help="the store to send to (default: yours, $MLFLOW_TRACKING_URI or the project's; a journal naming another is refused)",
    )
    return parser


if __name__ == "__main__":  # --help and a bad flag answer before the imports below, which take seconds on a busy machine
    options().parse_args()


from mlflow.exceptions import MlflowException

from daqn.errors import shown
from daqn.policy import mlflow_model
from daqn.study import record
from daqn.torchfile import UnreadableFile
from daqn.tracking import offline, runs, store


def journals(folder: Path) -> list[Path]:
    return [folder] if offline.is_journal(folder) else sorted(p.parent for p in folder.rglob(offline.RUN_FILE))


def main(argv: list[str] | None = None) -> int:
    parser = options()
    args = parser.parse_args(argv)
    found = [journal for folder in args.folders for journal in journals(folder)]
    if not found:
        print(f"error: no run journal ({offline.RUN_FILE}) in {', '.join(map(shown, args.folders))}", file=sys.stderr)
        return 2
    for journal in found:
        try:
            run_id, points, files = runs.upload(
                journal, args.tracking_uri, model=mlflow_model.kept_policy, finished=record.uploaded
            )
        except (offline.DamagedJournal, UnreadableFile) as refused:
            print(f"error: {shown(journal, 300)} refused, nothing of it was sent: {refused}", file=sys.stderr)
            return 2
        except (MlflowException, OSError) as error:
            print(
                f"error: {shown(journal, 300)}: the store still refuses it ({store.first_line(error)}); nothing is lost, "
                "try again later",
                file=sys.stderr,
            )
            return 1
        print(f"run {run_id}: {points} metric points and {files} artifacts sent from {shown(journal, 300)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
