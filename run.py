"""DAQN entry point: `python run.py --help` lists every command, the config groups and their options."""

from daqn.cli import hydra_app, run_experiment

main = hydra_app("config", run_experiment)

if __name__ == "__main__":
    main()
