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
from analysis.verdict import BASELINE, DIFF, IQM, MIN_SEEDS, P_IMPROVE, Study, order


def _save(fig, out: Path, stem: str) -> list[Path]:
    fig.tight_layout()
    paths = [out / f"{stem}.png", out / f"{stem}.pdf"]
    for path in paths:
        fig.savefig(path, dpi=150)
    plt.close(fig)
    return paths


STAR_SPACING = 0.015  # of the x range, between the paper's stars that share a step


def star_positions(rows: list[dict], last: float) -> list[tuple[str, float, float]]:
    """(variant, x, value) of each paper value at a step the curves reach; stars that share a step
    stand side by side, so that none hides another."""
    shown = [r for r in rows if r.get("paper_step") is not None and np.isfinite(r["paper_step"])]
    shown = [r for r in shown if r["paper_step"] <= 1.05 * last]
    positions = []
    for step in sorted({r["paper_step"] for r in shown}):
        together = [r for r in shown if r["paper_step"] == step]
        for k, row in enumerate(together):
            positions.append((row["variant"], step + (k - (len(together) - 1) / 2) * STAR_SPACING * last, row["paper"]))
    return positions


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
        band = f"95% t interval of the mean over {'/'.join(map(str, counts))} seeds (as the table's means)"
        ax.fill_between([], [], [], color="grey", alpha=0.18, label=band)
    if min(counts) < MIN_SEEDS:
        ax.plot([], [], color="grey", alpha=0.3, linewidth=0.8, label=f"each seed (under {MIN_SEEDS}: no interval)")
    stars = star_positions(study.results.to_dict("records"), last)
    for variant, x, value in stars:
        ax.scatter([x], [value], marker="*", s=90, color=colours[variant], zorder=3, edgecolors="white", linewidths=0.5)
    if stars:
        ax.scatter([], [], marker="*", s=90, color="grey", label="the paper's value")
    chance = CHANCE.get(study.env or "")
    if chance and chance[0] == study.metric:
        ax.axhline(chance[1], color="black", linestyle=":", linewidth=1, label=f"chance ({chance[1]:.2f})")
    if study.threshold is not None:
        ax.axhline(study.threshold, color="grey", linestyle="--", linewidth=1,
                   label=f"threshold {study.threshold:.3g}: {study.threshold_how}")  # fmt: skip
    ax.set_xlabel("DQN training steps")
    ax.set_ylabel(words.on_axis(study.metric))
    ax.set_title(title or f"{words.env_name(study.env)}: {words.on_axis(study.metric).lower()} while training")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, out, stem)


def aggregates(study: Study, out: Path, stem: str) -> list[Path]:
    return _save(aggregates_figure(study), out, stem)


def aggregates_figure(study: Study):
    """Per variant, with intervals: the paired difference from the baseline (the headline), the IQM at the
    table's step and the probability of improving on the baseline; each variant named with its seeds."""
    rows = study.results.to_dict("records")
    on_metric = words.in_sentence(study.metric)
    panels = (
        (DIFF, f"paired difference from {BASELINE} (t interval)", f"{on_metric} at step {study.step}", 0.0),
        (IQM, "interquartile mean (BCa bootstrap)", f"{on_metric} at step {study.step}", None),
        (P_IMPROVE, f"P(variant > {BASELINE}) (BCa bootstrap)", "probability over seed pairs", 0.5),
    )
    fig, axes = plt.subplots(1, len(panels), figsize=(12.0, 0.5 * len(rows) + 2.0), sharey=True)
    y = np.arange(len(rows))[::-1]
    for axis, (column, title, label, reference) in zip(axes, panels, strict=True):
        for k, (yi, r) in enumerate(zip(y, rows, strict=True)):
            value = r.get(column.key, np.nan)
            if value is None or not np.isfinite(value):
                continue
            lo, hi = r[column.low], r[column.high]
            if r["seeds"] >= MIN_SEEDS and np.isfinite(lo) and np.isfinite(hi):  # a variant keeps its curve's colour
                axis.plot([lo, hi], [yi, yi], linewidth=6, alpha=0.35, solid_capstyle="butt", color=f"C{k}")
            axis.plot([value], [yi], "k|", markersize=14)
        if reference is not None:
            axis.axvline(reference, color="grey", linestyle="--", linewidth=1)
        axis.set_title(title, fontsize=10)
        axis.set_xlabel(label)
        axis.grid(axis="x", alpha=0.3)
    axes[-1].set_xlim(0, 1)
    axes[0].set_yticks(y, [f"{r['variant']} ({r['seeds']} seeds)" for r in rows])
    axes[0].set_ylim(-0.6, len(rows) - 0.4)
    fig.suptitle(
        f"{words.env_name(study.env)}: each variant against {BASELINE}; bars are 95% intervals over seeds, each panel's "
        f"kind in its title (from {MIN_SEEDS} seeds on; fewer seeds: the value alone)", fontsize=10
    )  # fmt: skip
    return fig
