"""DAQN entry point: `python run.py --help` lists the config groups and their options."""

import hydra
from omegaconf import DictConfig

from daqn import pipeline


@hydra.main(version_base="1.3", config_path="conf", config_name="config")
def main(cfg: DictConfig) -> dict:
    return pipeline.run(cfg)


if __name__ == "__main__":
    main()
