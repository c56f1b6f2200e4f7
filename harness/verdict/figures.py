"""Every figure of the project, in one place: the paper's layout (Fig. 7/9) — three stacked panels, v_xd
and v_xr; F; v_ac and v_c — for the simulation and for each trial of a report (with the limit bands and
the supervisor's stop markers), and the report's timing histograms."""

from __future__ import annotations

from dataclasses import dataclass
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
#: One colour per signal, the same in every figure (a measured trace and its model share it).
COLORS = {"v_xd_mps": "C0", "v_xr_mps": "C1", "force_N": "C2", "v_ac_mps": "C3", "v_c_mps": "C4"}


@dataclass(frozen=True)
class Band:
    """A shaded acceptance band on one panel (0, 1, 2): ``lo(t)`` .. ``hi(t)``."""

    panel: int
    t_s: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    label: str


@dataclass(frozen=True)
class HLine:
    """A horizontal limit on one panel (e.g. the peak-force limit)."""

    panel: int
    y: float
    label: str


@dataclass(frozen=True)
class Marker:
    """A vertical marker across all panels at ``t_s`` (e.g. the supervisor's stop)."""

    t_s: float
    label: str


def plain_text(text: str) -> str:
    """Text for a matplotlib label, shown literally (no mathtext from ``$``)."""
    return text.replace("$", r"\$")


def plot_paper_layout(axes: Sequence, t_s: np.ndarray, signals: Mapping[str, np.ndarray], *,
                      label_suffix: str = "", style: str = "-", alpha: float = 1.0) -> None:
    """Draw one run's traces on the three axes of a paper-layout column."""
    for ax, panel in zip(axes, PANELS):
        for key, label in panel:
            if key in signals:
                ax.plot(t_s, signals[key], style, label=label + label_suffix, alpha=alpha, lw=1.2,
                        color=COLORS[key])


def finish_axes(axes: Sequence, title: str = "") -> None:
    for ax, ylabel in zip(axes, Y_LABELS):
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=7)
    axes[-1].set_xlabel("time [s]")
    if title:
        axes[0].set_title(title, fontsize=10)


def _save(fig, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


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
    return _save(fig, path)


def trial_figure(title: str, t_s: np.ndarray, signals: Mapping[str, np.ndarray], path: Path, *,
                 model: Mapping[str, np.ndarray] | None = None, bands: Sequence[Band] = (),
                 hlines: Sequence[HLine] = (), markers: Sequence[Marker] = ()) -> Path:
    """A trial in the paper's Fig. 9 layout: measured (solid), design model (dashed), acceptance bands
    (shaded), limits (red dashed) and stop markers (black dash-dotted)."""
    fig, axes = plt.subplots(3, 1, figsize=(7, 7.5), sharex=True)
    for band in bands:
        axes[band.panel].fill_between(band.t_s, band.lo, band.hi, color="0.5", alpha=0.18, lw=0, label=band.label)
    if len(t_s):
        plot_paper_layout(axes, t_s, signals, label_suffix=" measured")
    if model:
        plot_paper_layout(axes, model["t_s"], model, label_suffix=" model", style="--", alpha=0.8)
    for h in hlines:
        axes[h.panel].axhline(h.y, color="red", ls="--", lw=1.0, label=plain_text(h.label) or None)
    for m in markers:
        for k, ax in enumerate(axes):
            ax.axvline(m.t_s, color="k", ls="-.", lw=1.4, label=plain_text(m.label) if k == 0 else None)
    finish_axes(axes, plain_text(title))
    axes[-1].set_xlabel("trial time [s]")
    return _save(fig, path)


def histogram_figure(title: str, panels: Sequence[tuple[str, np.ndarray, float | None]], path: Path) -> Path:
    """One histogram per (label, values in ms, limit in ms or None) side by side, the limit as a red line
    and the sample's p99 as a dotted one."""
    fig, axes = plt.subplots(1, len(panels), figsize=(4.0 * len(panels), 3.2), squeeze=False)
    for ax, (label, values_ms, limit_ms) in zip(axes[0], panels):
        v = np.asarray(values_ms, np.float64)
        v = v[np.isfinite(v)]
        if len(v):
            ax.hist(v, bins=min(40, max(5, int(np.sqrt(len(v))))), color="C0", alpha=0.8)
            ax.axvline(float(np.percentile(v, 99)), color="k", ls=":", lw=1.0, label="p99")
        else:
            ax.text(0.5, 0.5, "no samples", ha="center", va="center", transform=ax.transAxes)
        if limit_ms is not None:
            ax.axvline(limit_ms, color="red", ls="--", lw=1.0, label=f"p99 limit {limit_ms:g} ms")
        ax.set_xlabel(f"{label} [ms]")
        ax.set_title(f"{label} (n = {len(v)})", fontsize=9)
        ax.grid(True, alpha=0.3)
        if len(v) or limit_ms is not None:
            ax.legend(fontsize=7)
    fig.suptitle(plain_text(title), fontsize=10)
    return _save(fig, path)
