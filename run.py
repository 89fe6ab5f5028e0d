"""DAQN entry point: `python run.py --help` lists every command, the config groups and their options."""

from daqn import pipeline
from daqn.cli import hydra_app

main = hydra_app("config", pipeline.run_job)

if __name__ == "__main__":
    main()
