"""DAQN entry point: `python run.py --help` lists the config groups and their options."""

import sys

import hydra
from omegaconf import DictConfig

from daqn import pipeline

# Hydra's argparse takes overrides as one positional list, so `a=1 -m seed=0,1` would fail;
# moving the value-less multirun flag to the front lets users write it anywhere.
MULTIRUN_FLAGS = ("-m", "--multirun")


@hydra.main(version_base="1.3", config_path="conf", config_name="config")
def main(cfg: DictConfig) -> dict:
    return pipeline.run(cfg)


if __name__ == "__main__":
    args = sys.argv[1:]
    sys.argv[1:] = [a for a in args if a in MULTIRUN_FLAGS] + [a for a in args if a not in MULTIRUN_FLAGS]
    main()
