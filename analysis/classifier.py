"""The RPS pre-experiment table (paper Table I) from the `rps-classifier` MLflow runs.

python -m analysis.classifier --out reports/classifier [--experiment rps-classifier]
"""

import argparse
from pathlib import Path


def options() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m analysis.classifier", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--experiment", default="rps-classifier")
    parser.add_argument("--out", required=True)
    parser.add_argument("--tracking-uri", default=None)
    return parser


if __name__ == "__main__":  # --help and a bad flag answer before the imports below, which take seconds on a busy machine
    options().parse_args()


import mlflow
import pandas as pd

from analysis import frame, stats
from analysis.paper import CLASSIFIER_ACCURACY
from daqn.tracking.store import tracking_uri


def accuracy_table(tracking: str, experiment: str) -> pd.DataFrame:
    client = mlflow.MlflowClient(tracking)
    finals: dict[str, list[float]] = {}
    for run in frame.search(client, [experiment], stage="classifier"):
        if run.info.status == "FINISHED" and "test/accuracy" in run.data.metrics:
            finals.setdefault(run.data.tags["network"], []).append(run.data.metrics["test/accuracy"])
    rows = []
    for network in sorted(finals, key=lambda n: (len(n), n)):  # i, ii, iii, iv, v
        mean, low, high = stats.mean_ci(finals[network])
        rows.append(
            {
                "network": network,
                "trials": len(finals[network]),
                "accuracy": mean,
                "ci_low": low,
                "ci_high": high,
                "paper": CLASSIFIER_ACCURACY.get(network),
            }
        )
    return pd.DataFrame(rows)


def markdown(table: pd.DataFrame) -> str:
    lines = ["| network | trials | test accuracy % (mean [95% CI]) | paper % |", "|---|---|---|---|"]
    for r in table.to_dict("records"):
        lines.append(
            f"| {r['network']} | {r['trials']} | {r['accuracy']:.1f} [{r['ci_low']:.1f}, {r['ci_high']:.1f}] | {r['paper']} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> pd.DataFrame:
    parser = options()
    args = parser.parse_args(argv)
    table = accuracy_table(tracking_uri(args.tracking_uri), args.experiment)
    if table.empty:
        raise SystemExit(
            f"no finished classifier runs in experiment {args.experiment!r}; run python -m daqn.commands.preexperiment"
        )
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "classifier.csv").write_text(table.to_csv(index=False))
    (out / "classifier.md").write_text(markdown(table))
    print(markdown(table))
    return table


if __name__ == "__main__":
    main()
