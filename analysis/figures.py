"""Figures a paper could print: learning curves with their bands explained, the paper's values,
chance and the threshold; and rliable-style aggregates (IQM and probability of improvement, each
with its 95% bootstrap interval) per variant."""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from analysis import stats, words
from analysis.paper import CHANCE
from analysis.verdict import BASELINE, IQM, MIN_SEEDS, P_IMPROVE, Study, order


def _save(fig, out: Path, stem: str) -> list[Path]:
    fig.tight_layout()
    paths = [out / f"{stem}.png", out / f"{stem}.pdf"]
    for path in paths:
        fig.savefig(path, dpi=150)
    plt.close(fig)
    return paths


def curves(study: Study, out: Path, stem: str, title: str | None = None) -> list[Path]:
    fig, ax = plt.subplots(figsize=(7.0, 4.4))
    colours = {}
    last = max(float(t.columns.max()) for t in study.tables.values())
    for variant in order(study.tables):
        table = study.tables[variant]
        mean, low, high = stats.curve_band(table)
        steps = table.columns.to_numpy(float)
        (line,) = ax.plot(steps, mean, label=f"{variant} (mean of {len(table)} seeds)")
        colours[variant] = line.get_color()
        if len(table) >= MIN_SEEDS:
            ax.fill_between(steps, low, high, alpha=0.18, color=line.get_color(), linewidth=0)
        else:  # too few seeds for an interval: the seeds themselves
            ax.plot(steps, table.to_numpy(float).T, color=line.get_color(), alpha=0.3, linewidth=0.8)
    counts = sorted({len(t) for t in study.tables.values()})
    if max(counts) >= MIN_SEEDS:
        band = f"95% bootstrap CI of the mean over {'/'.join(map(str, counts))} seeds"
        ax.fill_between([], [], [], color="grey", alpha=0.18, label=band)
    if min(counts) < MIN_SEEDS:
        ax.plot([], [], color="grey", alpha=0.3, linewidth=0.8, label=f"each seed (under {MIN_SEEDS}: no interval)")
    for row in study.results.to_dict("records"):
        paper_step = row.get("paper_step")
        if paper_step is not None and np.isfinite(paper_step) and paper_step <= 1.05 * last:
            ax.scatter([paper_step], [row["paper"]], marker="*", s=90, color=colours[row["variant"]], zorder=3)
    if any(np.isfinite(r.get("paper_step", np.nan)) and r["paper_step"] <= 1.05 * last for r in study.results.to_dict("records")):
        ax.scatter([], [], marker="*", s=90, color="grey", label="the paper's value")
    chance = CHANCE.get(study.env or "")
    if chance and chance[0] == study.metric:
        ax.axhline(chance[1], color="black", linestyle=":", linewidth=1, label=f"chance ({chance[1]:.2f})")
    if study.threshold is not None:
        ax.axhline(study.threshold, color="grey", linestyle="--", linewidth=1, label=f"threshold ({study.threshold:.3g})")
    ax.set_xlabel("DQN training steps")
    ax.set_ylabel(words.on_axis(study.metric))
    ax.set_title(title or f"{words.env_name(study.env)}: {words.on_axis(study.metric).lower()} while training")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, out, stem)


def aggregates(study: Study, out: Path, stem: str) -> list[Path]:
    """Per variant, the IQM at the table's step and the probability of improving on the baseline, with intervals."""
    rows = study.results.to_dict("records")
    variants = [r["variant"] for r in rows]
    fig, (left, right) = plt.subplots(1, 2, figsize=(9.0, 0.5 * len(rows) + 1.8), sharey=True)
    y = np.arange(len(rows))[::-1]
    for axis, key, low, high, label in (
        (left, IQM.key, IQM.low, IQM.high, f"IQM of {words.in_sentence(study.metric)} at step {study.step}"),
        (right, P_IMPROVE.key, P_IMPROVE.low, P_IMPROVE.high, f"P(variant > {BASELINE})"),
    ):
        for k, (yi, r) in enumerate(zip(y, rows, strict=True)):
            value = r.get(key, np.nan)
            if value is None or not np.isfinite(value):
                continue
            lo, hi = r[low], r[high]
            if r["seeds"] >= MIN_SEEDS and np.isfinite(lo) and np.isfinite(hi):  # a variant keeps its curve's colour
                axis.plot([lo, hi], [yi, yi], linewidth=6, alpha=0.35, solid_capstyle="butt", color=f"C{k}")
            axis.plot([value], [yi], "k|", markersize=14)
        axis.set_xlabel(label)
        axis.grid(axis="x", alpha=0.3)
    right.axvline(0.5, color="grey", linestyle="--", linewidth=1)
    right.set_xlim(0, 1)
    left.set_yticks(y, variants)
    left.set_ylim(-0.6, len(rows) - 0.4)
    fig.suptitle(
        f"{words.env_name(study.env)}: bars are 95% bootstrap intervals over seeds (from {MIN_SEEDS} seeds on)", fontsize=9
    )
    return _save(fig, out, stem)
