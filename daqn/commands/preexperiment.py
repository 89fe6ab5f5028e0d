"""The RPS pre-experiment: which candidate network classifies the hand images best?

python -m daqn.commands.preexperiment [overrides]   trains networks i-v (paper Table I) as supervised
4-class classifiers, logs each trial to MLflow (experiment `rps-classifier`) and prints the
accuracy table beside the paper's.
"""

if __name__ == "__main__":  # --help answers before the imports below, which load torch (seconds on a busy machine)
    from daqn.cli import answer_help

    answer_help(__doc__)

import logging

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from analysis.paper import CLASSIFIER_ACCURACY
from daqn import optim
from daqn.cli import hydra_app
from daqn.data import imageset
from daqn.data.classes import CLASSES
from daqn.errors import ConfigError, positive_int
from daqn.nets import QNetwork
from daqn.policy.files import greedy_actions
from daqn.study import record
from daqn.tracking import runs
from daqn.tracking.store import Store

log = logging.getLogger(__name__)


def train_classifier(spec: list, cfg: DictConfig, image_set: imageset.ImageSet, seed: int, log_metrics) -> float:
    """Train one classifier (encoder + 4-way output); return its final test accuracy in %."""
    network = OmegaConf.merge(cfg.env.network, {"encoder": spec})
    assert isinstance(network, DictConfig)
    torch.manual_seed(seed)
    device = torch.device(cfg.device)
    model = QNetwork(network, image_set.images.shape[1:], len(CLASSES)).to(device)  # outputs are class logits
    optimizer = optim.make(cfg.classifier.optimizer, model.parameters(), cfg.classifier.lr, where="classifier")
    train_x, train_labels = image_set.split("train")
    test_x, test_y = image_set.split("test")
    train_y = torch.from_numpy(train_labels)
    order = torch.Generator().manual_seed(seed)
    accuracy = 0.0
    for epoch in range(1, cfg.classifier.epochs + 1):
        model.train()
        losses = []
        for idx in torch.randperm(len(train_y), generator=order).split(cfg.classifier.batch_size):
            x = torch.from_numpy(train_x[idx.numpy()]).to(device)
            y = train_y[idx].to(device)
            losses.append(optim.descend(optimizer, torch.nn.functional.cross_entropy(model(x), y)))
        model.eval()
        accuracy = 100.0 * float(np.mean(greedy_actions(model, test_x) == np.asarray(test_y)))
        log_metrics({"train/loss": float(np.mean(losses)), "test/accuracy": accuracy}, epoch)
        log.info("epoch %d/%d: loss %.4f, test accuracy %.2f%%", epoch, cfg.classifier.epochs, np.mean(losses), accuracy)
    return accuracy


def table(results: dict[str, list[float]], paper: dict[str, float]) -> str:
    """Our accuracies beside the paper's (Table I, analysis.paper)."""
    lines = ["| network | accuracy % (mean ± std) | trials | paper % |", "|---|---|---|---|"]
    for name, accs in results.items():
        lines.append(f"| {name} | {np.mean(accs):.1f} ± {np.std(accs):.1f} | {len(accs)} | {paper.get(name, '–')} |")
    return "\n".join(lines)


def run(cfg: DictConfig) -> dict[str, list[float]]:
    unknown = [n for n in cfg.classifier.networks if n not in cfg.classifier.specs]
    if unknown:
        raise ConfigError(f"classifier.networks has {', '.join(unknown)}; valid: {', '.join(cfg.classifier.specs)}")
    optim.check_optimizer(cfg.classifier.optimizer, cfg.classifier.lr, "classifier")
    for key in ("epochs", "trials", "batch_size"):
        positive_int(cfg.classifier[key], f"classifier.{key}")
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    image_set = imageset.for_env(cfg.env)
    results: dict[str, list[float]] = {}
    opened = Store.open(cfg.tracking)
    job = record.job_context(cfg, opened)
    for name in cfg.classifier.networks:
        for trial in range(cfg.classifier.trials):
            tags = {"network": name, "trial": str(trial)}
            with record.start(cfg, opened, job, "classifier", f"net-{name}-trial{trial}", tags) as run:
                run.log_params(runs.flatten(OmegaConf.masked_copy(cfg, ["env", "classifier", "seed"])))
                accuracy = train_classifier(cfg.classifier.specs[name], cfg, image_set, cfg.seed + trial, run.log_metrics)
            results.setdefault(name, []).append(accuracy)
    print("\n" + table(results, CLASSIFIER_ACCURACY) + "\n", flush=True)
    return results


main = hydra_app("preexperiment", run, usage=__doc__)


if __name__ == "__main__":
    main()
