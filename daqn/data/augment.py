"""Random shifts, rotations and flips of image batches: `autoencoder.augment` for pretraining,
and the contrastive objective's augmented positives."""

import math

import torch
from omegaconf import DictConfig

from daqn.errors import ConfigError, number_in

AUGMENTS = ("shift", "rotate", "flip")


def check_augment(aug: object) -> None:
    """`autoencoder.augment` is null or a section of shift (a fraction), rotate (degrees) and flip (true/false)."""
    if aug is None:
        return
    if not isinstance(aug, DictConfig) or set(aug) - set(AUGMENTS):
        shown = aug if not isinstance(aug, DictConfig) else ", ".join(sorted(set(aug) - set(AUGMENTS)))
        raise ConfigError(f"autoencoder.augment={shown}; it must be null or a section with {', '.join(AUGMENTS)}")
    number_in(aug.get("shift", 0), "autoencoder.augment.shift", 0.0, 1.0)
    number_in(aug.get("rotate", 0), "autoencoder.augment.rotate", 0.0, 180.0)
    if not isinstance(aug.get("flip", False), bool):
        raise ConfigError(f"autoencoder.augment.flip={aug.flip!r}; it must be true or false")


def augment(x: torch.Tensor, aug: DictConfig, generator: torch.Generator) -> torch.Tensor:
    """Random shift, rotation and horizontal flip of an image batch (N, C, H, W), on x's device."""
    n = x.shape[0]
    draws = torch.rand(n, 4, generator=generator).to(x.device)
    angle = (draws[:, 0] * 2 - 1) * math.radians(aug.rotate)
    flip = torch.where(draws[:, 1] < 0.5, -1.0, 1.0) if aug.flip else torch.ones(n, device=x.device)
    shift = (draws[:, 2:] * 2 - 1) * aug.shift * 2  # affine_grid spans [-1, 1]: a width is 2
    cos, sin = torch.cos(angle), torch.sin(angle)
    theta = torch.stack([torch.stack([cos * flip, -sin, shift[:, 0]], 1), torch.stack([sin * flip, cos, shift[:, 1]], 1)], 1)
    grid = torch.nn.functional.affine_grid(theta, list(x.shape), align_corners=False)
    return torch.nn.functional.grid_sample(x, grid, padding_mode="border", align_corners=False)
