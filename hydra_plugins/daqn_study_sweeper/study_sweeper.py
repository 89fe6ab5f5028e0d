"""The sweeper of every `python run.py -m`: Hydra's basic sweeper, and with `study.until=decided` a
sequential one that runs the study's seeds in batches and stops when every variant is decided.

It lives under `hydra_plugins` because Hydra instantiates sweepers from there only. Each batch goes
through the configured launcher (joblib, Ray, Slurm) like any other sweep's jobs; after each,
`look` (the analysis's `report.sweep_look`, given in conf/hydra/sweeper/study.yaml, so the study
never imports the analysis) reads the finished runs from MLflow, records the look on the sweep's
parent run and says whether every variant is decided.

Hydra imports every module of `hydra_plugins` on every start, `--help` included: this one imports MLflow, Optuna
and the study's modules (seconds) only when it sweeps; its helpers' names start with `_`, which Hydra's scan skips.
"""

import logging
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.utils import JobReturn
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig

from daqn.errors import ConfigError
from hydra_plugins.daqn_study_sweeper._callables import Check, Look

log = logging.getLogger(__name__)


class StudySweeper(BasicSweeper):
    def __init__(
        self,
        max_batch_size: int | None = None,
        params: dict[str, str] | None = None,
        look: Look | None = None,
        check: Check | None = None,
    ):
        super().__init__(max_batch_size, params)
        self.look, self.check = look, check

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig) -> None:
        from daqn.study import sweep_run
        from hydra_plugins.daqn_study_sweeper import _grouping as grouping
        from hydra_plugins.daqn_study_sweeper._progress import Counting

        super().setup(hydra_context=hydra_context, task_function=task_function, config=config)
        assert self.launcher is not None
        parallel = config.launch.parallel if config.hydra.launcher.get("n_jobs") is not None else None
        counted = Counting(self.launcher, Path(config.hydra.sweep.dir), parallel, bool(config.log.verbose))
        try:  # the seeds of one variant K to a process (launch.seeds_per_process), in every kind of sweep
            self.launcher = grouping.wrap(counted, config.launch.seeds_per_process)  # type: ignore[arg-type]
        except ConfigError as error:
            sweep_run.refuse(error)

    def sweep(self, arguments: list[str]) -> Any:
        from daqn.study import plan, sweep_run, tune
        from daqn.tracking import sweep
        from daqn.tracking.store import Store
        from hydra_plugins.daqn_study_sweeper._tuning import TuningStudy

        assert self.config is not None
        design = plan.sequential_design(self.config)
        tuning = tune.tuning(self.config)
        if tuning is not None:
            assert self.check is not None
            try:
                return TuningStudy(self, tuning, arguments, self.check).run()
            except ConfigError as error:  # before any trial, or an arm left with no finished trial: one line, the parent FAILED
                opened = Store.open(self.config.tracking)
                parent = sweep.parent_run(opened.uri, self.config.launch.sweep)
                if parent is not None:
                    opened.client.set_tag(parent, "refused", str(error)[:5000])
                    opened.client.set_terminated(parent, "FAILED")
                sweep_run.refuse(error)
        try:
            return super().sweep(arguments) if design is None else self._sequential(design, arguments)
        except Exception:  # Hydra re-raises a failed job's error after its batch: one line per failed job instead
            failures = self._failures()
            if not failures:
                raise
            for job, cause in failures:
                overrides, _, why = cause.partition(" -> ")
                print(f"error: job #{job} ({overrides}) failed: {why}", file=sys.stderr, flush=True)
            raise SystemExit(1) from None

    def _failures(self) -> list[tuple[str, str]]:
        """The jobs this sweep's parent run records as failed (daqn.study.sweep_run), each with its one-line cause."""
        from daqn.study import sweep_run
        from daqn.tracking import sweep
        from daqn.tracking.store import Store

        assert self.config is not None
        opened = Store.open(self.config.tracking)
        parent = sweep.parent_run(opened.uri, self.config.launch.sweep)
        tags = opened.client.get_run(parent).data.tags if parent else {}
        return sorted((k.partition(".")[2], v.splitlines()[0]) for k, v in tags.items() if k.startswith(sweep_run.FAILED_JOB))

    def _sequential(self, design: dict, arguments: list[str]) -> list[Sequence[JobReturn]]:
        from daqn.study import plan
        from daqn.tracking import sweep
        from daqn.tracking.store import Store

        assert self.config is not None and self.launcher is not None and self.hydra_context is not None and self.look
        parser = OverridesParser.create(config_loader=self.hydra_context.config_loader)
        given = [f"{k}={v}" for k, v in self.params.items() if k != "seed"] + list(arguments)
        others = self.split_arguments(parser.parse_overrides(given), None)[0]
        opened = Store.open(self.config.tracking)
        parent = sweep.parent_run(opened.uri, self.config.launch.sweep)
        if parent is None:
            raise ConfigError("a sequential study records its looks on its sweep's parent run, and none was found")
        returns: list[Sequence[JobReturn]] = []
        done = 0
        for seeds in plan.looks(design):
            batch = [[f"seed={seed}", *other] for seed in range(done, seeds) for other in others]
            self.validate_batch_is_legal(batch)
            log.info("sequential study: seeds %d-%d of at most %d (%d jobs)", done, seeds - 1, design["max_seeds"], len(batch))
            results = self.launcher.launch(batch, initial_job_idx=sum(len(r) for r in returns))
            for result in results:
                _ = result.return_value  # a failed job ends the study, as it ends a basic sweep
            returns.append(results)
            done = seeds
            if self.look(opened.client, parent, self.config.tracking.experiment, design, done):
                break
        return returns
