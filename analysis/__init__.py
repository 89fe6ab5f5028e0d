"""MLflow runs -> one tidy pandas frame -> the paper's figures and tables."""

import argparse


def command_parser(prog: str, doc: str | None, logged: str) -> argparse.ArgumentParser:
    """An analysis command's parser with the flags that choose its runs; `logged`: what `--parent` gets.
    Light on purpose: the commands answer --help before their heavy imports."""
    parser = argparse.ArgumentParser(prog=prog, description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--experiment", action="append", required=True, help="MLflow experiment (repeatable)")
    parser.add_argument("--parent", default=None, help=f"a sweep's parent run id: its jobs, and {logged} is logged to it")
    parser.add_argument("--sweep-id", default=None, help="a sweep's folder (tag sweep_id): the runs it created")
    return parser
