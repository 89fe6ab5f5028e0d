"""What each pretraining corpus gives the RPS encoder, measured without any DQN.

python -m daqn.commands.probe [probe.out=reports/probe] [probe.corpora=[none,all,background,mnist]] [overrides as for run.py]
e.g.  python -m daqn.commands.probe preset=rps_small

For every corpus, the auto-encoder of `pretrain=<corpus>` is trained as a DAQN run would train it
(`none`: the randomly initialised encoder a DQN starts from), then measured on the held-out hands:
- `recon_mse`: its reconstruction error on test hand images;
- `probe_acc`: accuracy of a linear read-out (ridge regression on the frozen encoder's features,
  fitted on training hands) at telling rock, paper and scissors apart: how much of what the
  game needs the encoder already keeps;
- `edge_filters`: mean orientation coherence of the first-layer filters (1 = a clean oriented
  edge, 0 = no orientation): edge detectors are what natural images teach;
- `feature_norm` and `active`: the mean L2 norm of the features the Q head sees, and the share of
  units active on a test hand: a larger norm is a larger step for the head under SGD, so a corpus
  can speed early learning by scale alone, not by what its features mean.
For the generated image set it also compares hand pixels with scene pixels (texture, and how many
scene pixels a classic skin-colour detector accepts), since real cameras show no such gap.
Writes probe.md and filters.png to probe.out.
"""

if __name__ == "__main__":  # --help answers before the imports below, which load torch (seconds on a busy machine)
    from daqn.cli import answer_help

    answer_help(__doc__)

import math
from pathlib import Path

import cv2
import hydra
import numpy as np
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from daqn import envs, paths, pretraining
from daqn.cli import hydra_app
from daqn.corpora import Corpus
from daqn.data import imageset, synthetic
from daqn.data.classes import HANDS
from daqn.data.contact_sheet import save_png
from daqn.errors import ConfigError
from daqn.nets import AutoEncoder, EncoderModel, initialise
from daqn.objectives import Objective


@torch.no_grad()
def features(encoder: torch.nn.Module, ae: EncoderModel, x: np.ndarray, batch: int = 256) -> torch.Tensor:
    return torch.cat([encoder(ae.preprocess(torch.from_numpy(np.asarray(x[i : i + batch])))) for i in range(0, len(x), batch)])


def probe_accuracy(
    train_f: torch.Tensor, train_y: np.ndarray, test_f: torch.Tensor, test_y: np.ndarray, ridge: float = 1e-2
) -> float:
    """A ridge-regression read-out on standardised features, fitted on one split, scored on the other."""
    mean, std = train_f.mean(0), train_f.std(0) + 1e-6
    a, b = (train_f - mean) / std, (test_f - mean) / std
    a, b = torch.cat([a, torch.ones(len(a), 1)], 1).double(), torch.cat([b, torch.ones(len(b), 1)], 1).double()
    targets = torch.nn.functional.one_hot(torch.from_numpy(train_y), 3).double()
    weights = torch.linalg.solve(a.T @ a + ridge * len(a) * torch.eye(a.shape[1], dtype=a.dtype), a.T @ targets)
    return float(((b @ weights).argmax(1).numpy() == test_y).mean())


def edge_coherence(conv_weight: torch.Tensor) -> float:
    """Mean structure-tensor coherence (λ1 - λ2) / (λ1 + λ2) of each filter's grey kernel."""
    values = []
    for kernel in conv_weight.detach().sum(1).numpy().astype(np.float64):
        gy, gx = np.gradient(kernel)
        jxx, jyy, jxy = (gx * gx).sum(), (gy * gy).sum(), (gx * gy).sum()
        trace = jxx + jyy
        values.append(np.sqrt((jxx - jyy) ** 2 + 4 * jxy**2) / trace if trace > 0 else 0.0)
    return float(np.mean(values))


OBJECTIVES = tuple(sorted(p.stem for p in (paths.CONF / "objective").glob("*.yaml")))  # conf/objective/


def pretrained(cfg: DictConfig, source: Corpus) -> EncoderModel:
    """The model a DAQN run of this config would pretrain (a corpus that does not pretrain: the random encoder a DQN
    starts from)."""
    shape = (cfg.env.image_size, cfg.env.image_size, 3)
    objective = Objective.of(cfg.pretrain.objective)
    if not source.pretrains:
        torch.manual_seed(cfg.seed)
        return initialise(AutoEncoder(cfg.env.network, shape), cfg.semantics.init)
    plugin = envs.plugin(cfg.env)
    data = source.observations(plugin, cfg.seed)
    print(f"  pretraining ({objective.name}) on {len(data)} {source.name} images for {cfg.autoencoder.epochs} epochs", flush=True)
    return pretraining.fit(
        objective,
        cfg.env.network,
        data,
        cfg.autoencoder,
        cfg.seed,
        torch.device("cpu"),
        lambda m, s: None,
        cfg.semantics.init,
        source.stride(plugin),
    )


def measure(ae: EncoderModel, image_set: imageset.ImageSet) -> dict[str, float]:
    """Read-out, filters and features of a pretrained encoder; the reconstruction error where it has a decoder."""
    (train_x, train_y), (test_x, test_y) = image_set.split("train", HANDS), image_set.split("test", HANDS)
    ae.eval()
    recon = math.nan
    if isinstance(ae, AutoEncoder):
        with torch.no_grad():
            x = ae.preprocess(torch.from_numpy(np.asarray(test_x)))
            recon = float(torch.nn.functional.mse_loss(ae(x), x))
    first_conv = next(m for m in ae.encoder.modules() if isinstance(m, torch.nn.Conv2d))
    test_f = features(ae.encoder, ae, test_x)
    return {
        "recon_mse": recon,
        "probe_acc": probe_accuracy(features(ae.encoder, ae, train_x), train_y, test_f, test_y),
        "edge_filters": edge_coherence(first_conv.weight),
        "feature_norm": float(test_f.norm(dim=1).mean()),
        "active": float((test_f > 0).float().mean()),
    }


def skin(rgb: np.ndarray) -> np.ndarray:
    """The classic YCrCb skin-colour box (Cr 133-173, Cb 77-127)."""
    ycrcb = cv2.cvtColor(rgb, cv2.COLOR_RGB2YCrCb)
    return (ycrcb[..., 1] >= 133) & (ycrcb[..., 1] <= 173) & (ycrcb[..., 2] >= 77) & (ycrcb[..., 2] <= 127)


def hand_vs_scene(images_cfg: DictConfig, size: int, count: int = 300) -> dict[str, float]:
    """Pixel statistics of hands against their scenes, over `count` generated hand images."""
    scenes = [synthetic.make_scene(images_cfg.seed, k, size) for k in range(synthetic.SCENES)]
    texture: dict[str, list[float]] = {"hand": [], "scene": []}
    skin_rate: dict[str, list[float]] = {"hand": [], "scene": []}
    for i in range(count):
        rgb, mask = synthetic.render_with_mask(images_cfg.seed, i, i % 3, size, scenes, images_cfg.mid_change)
        grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)
        detail = np.abs(grey - cv2.GaussianBlur(grey, (0, 0), 2.0))
        is_skin = skin(rgb)
        for part, where in (("hand", mask), ("scene", ~mask)):
            if where.any():
                texture[part].append(detail[where].mean())
                skin_rate[part].append(is_skin[where].mean())
    return {
        "texture_hand": float(np.mean(texture["hand"])),
        "texture_scene": float(np.mean(texture["scene"])),
        "skin_hand": float(np.mean(skin_rate["hand"])),
        "skin_scene": float(np.mean(skin_rate["scene"])),
    }


def filter_sheet(filters: dict[str, torch.Tensor], path: Path, scale: int = 6) -> Path:
    """One row of first-layer filters per corpus, each scaled to its own range."""
    rows = []
    for name, weight in filters.items():
        tiles = []
        for kernel in weight.detach().numpy():
            k = kernel.transpose(1, 2, 0)
            k = (k - k.min()) / (np.ptp(k) + 1e-8)
            tiles.append(
                np.pad(
                    cv2.resize((k * 255).astype(np.uint8), None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST),
                    ((2, 2), (2, 2), (0, 0)),
                    constant_values=255,
                )
            )
        label = np.full((tiles[0].shape[0], 110, 3), 255, np.uint8)
        cv2.putText(label, name, (4, tiles[0].shape[0] // 2 + 5), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
        rows.append(np.concatenate([label, *tiles], axis=1))
    return save_png(np.concatenate(rows, axis=0), path)


def for_pair(corpus: str, objective: str) -> DictConfig:
    """This command's config with `pretrain=<corpus> objective=<objective>`: each is measured as a DAQN
    run would pretrain it."""
    chosen = ("pretrain=", "objective=")
    overrides = [o for o in HydraConfig.get().overrides.task if not o.lstrip("+~").startswith(chosen)]
    return hydra.compose(config_name="probe", overrides=[*overrides, f"pretrain={corpus}", f"objective={objective}"])


def run(probe_cfg: DictConfig) -> dict[str, dict[str, float]]:
    chosen, offered = list(probe_cfg.probe.corpora), ["none", *probe_cfg.env.corpora]  # what the env can pretrain on
    if unknown := sorted(set(chosen) - set(offered)):
        raise ConfigError(f"probe.corpora has {', '.join(unknown)}; valid: {', '.join(offered)}")
    out = Path(probe_cfg.probe.out)
    out.mkdir(parents=True, exist_ok=True)

    objectives = list(probe_cfg.probe.objectives)
    if unknown := sorted(set(objectives) - set(OBJECTIVES)):
        raise ConfigError(f"probe.objectives has {', '.join(unknown)}; valid: {', '.join(OBJECTIVES)}")
    results, filters = {}, {}
    for corpus, objective in ((c, o) for c in chosen for o in objectives):
        cfg = for_pair(corpus, objective)
        source = Corpus.of(cfg.pretrain)
        if not source.pretrains and corpus in results:
            continue  # an encoder nothing trains: measured once, whatever the objective
        if cfg.threads:
            torch.set_num_threads(cfg.threads)
        label = corpus if not source.pretrains or Objective.of(cfg.pretrain.objective).is_default else f"{corpus}+{objective}"
        print(f"{label}:", flush=True)
        model = pretrained(cfg, source)
        results[label] = measure(model, imageset.for_env(cfg.env))
        filters[label] = next(m for m in model.encoder.modules() if isinstance(m, torch.nn.Conv2d)).weight
        print("  " + ", ".join(f"{k}={v:.4f}" for k, v in results[label].items()), flush=True)

    lines = [
        "| corpus (+objective) | recon MSE on test hands | linear-probe accuracy (3 hands) | first-layer edge coherence "
        "| feature norm | active units |",
        "|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {c} | {r['recon_mse']:.4f} | {r['probe_acc']:.3f} | {r['edge_filters']:.3f} | {r['feature_norm']:.2f} "
        f"| {r['active']:.2f} |"
        for c, r in results.items()
    ]
    if not cfg.env.images.path:
        stats = hand_vs_scene(cfg.env.images, cfg.env.image_size)
        results["pixels"] = stats
        lines += [
            "",
            "| pixels | texture (mean abs high-pass) | share passing a skin-colour detector |",
            "|---|---|---|",
            f"| hand | {stats['texture_hand']:.2f} | {stats['skin_hand']:.3f} |",
            f"| scene | {stats['texture_scene']:.2f} | {stats['skin_scene']:.3f} |",
        ]
    table = "\n".join(lines) + "\n"
    (out / "probe.md").write_text(table)
    filter_sheet(filters, out / "filters.png")
    print("\n" + table + f"\nprobe.md and filters.png in {out}/")
    return results


main = hydra_app("probe", run, usage=__doc__)

if __name__ == "__main__":
    main()
