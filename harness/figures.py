"""Figures in the paper's layout (Fig. 7/9): three stacked panels — v_xd and v_xr; F; v_ac and v_c."""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

PANELS = (
    (("v_xd_mps", "$v_{x_d}$"), ("v_xr_mps", "$v_{x_r}$")),
    (("force_N", "$F$"),),
    (("v_ac_mps", "$v_{ac}$"), ("v_c_mps", "$v_c$")),
)
Y_LABELS = ("velocity [m/s]", "force [N]", "velocity [m/s]")


def plot_paper_layout(axes: Sequence, t_s: np.ndarray, signals: Mapping[str, np.ndarray], *,
                      label_suffix: str = "", style: str = "-", alpha: float = 1.0) -> None:
    """Draw one run's traces on the three axes of a paper-layout column."""
    for ax, panel in zip(axes, PANELS):
        for key, label in panel:
            if key in signals:
                ax.plot(t_s, signals[key], style, label=label + label_suffix, alpha=alpha, lw=1.2)


def finish_axes(axes: Sequence, title: str = "") -> None:
    for ax, ylabel in zip(axes, Y_LABELS):
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time [s]")
    if title:
        axes[0].set_title(title)


def paper_layout_figure(columns: Sequence[tuple[str, np.ndarray, Mapping[str, np.ndarray]]], path: Path,
                        overlays: Sequence[tuple[int, str, np.ndarray, Mapping[str, np.ndarray], str]] = ()) -> Path:
    """One column per (title, t, signals); ``overlays``: (column, suffix, t, signals, style) drawn on top."""
    fig, axes = plt.subplots(3, len(columns), figsize=(5.5 * len(columns), 7.5), sharex="col", squeeze=False)
    for j, (title, t_s, signals) in enumerate(columns):
        col = axes[:, j]
        plot_paper_layout(col, t_s, signals)
        for column, suffix, t2, s2, style in overlays:
            if column == j:
                plot_paper_layout(col, t2, s2, label_suffix=suffix, style=style, alpha=0.8)
        finish_axes(col, title)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
