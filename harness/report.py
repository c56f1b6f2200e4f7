"""Reports of an analysed recording: ``report.md``, one PNG per trial (paper Fig. 9 layout), ``junit.xml``."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

from rcbench.harness.analysis import CriterionResult, Recording, SuiteResult, TrialResult


def _fmt(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.4g}"


def _limit(c: CriterionResult) -> str:
    lim = f"[{c.limit[0]:g}, {c.limit[1]:g}]" if isinstance(c.limit, tuple) else f"{c.limit:g}"
    return f"{c.comparator} {lim}"


def _state(passed: bool | None) -> str:
    return "PASS" if passed else "n/a" if passed is None else "**FAIL**"


def _trial_state(trial: TrialResult) -> str:
    """A trial's verdict; an attempt replaced by a re-run after a platform stall says so."""
    return ("superseded" if trial.passed is False else "PASS (superseded)") if trial.superseded else _state(trial.passed)


def plot_trial(trial: TrialResult, path: Path) -> Path:
    """Three stacked panels as the paper's Fig. 9: v_xd and v_xr; F; v_ac and v_c (model dashed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s, m = trial.signals, trial.model
    fig, axes = plt.subplots(3, 1, figsize=(7, 7.5), sharex=True)
    t = s.get("trial_time_s")
    panels = (
        (axes[0], (("v_xd_mps", "$v_{x_d}$", "C0"), ("v_xr_mps", "$v_{x_r}$", "C1")), "velocity [m/s]"),
        (axes[1], (("force_N", "$F$", "C2"),), "force [N]"),
        (axes[2], (("v_ac_mps", "$v_{ac}$", "C3"), ("v_c_mps", "$v_c$", "C4")), "velocity [m/s]"),
    )
    for ax, series, ylabel in panels:
        for key, label, color in series:
            if t is not None and len(t):
                ax.plot(t, s[key], color=color, lw=1.2, label=f"{label} measured")
            if m:
                ax.plot(m["t_s"], m[key], color=color, lw=1.0, ls="--", alpha=0.8, label=f"{label} model")
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("trial time [s]")
    verdict = _trial_state(trial).replace("*", "")
    fig.suptitle(f"trial {trial.name}: {trial.spec.description if trial.spec else ''} — {verdict}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_junit(result: SuiteResult, path: Path) -> Path:
    judged = [t for t in result.trials if not t.superseded]
    suite = ET.Element("testsuite", name=f"rcbench.{result.suite_name}", tests=str(len(judged)),
                       failures=str(sum(not t.passed for t in judged)))
    for trial in judged:
        case = ET.SubElement(suite, "testcase", classname=f"rcbench.{result.suite_name}", name=trial.name,
                             time=f"{max(0, trial.t_end_ns - trial.t_start_ns) / 1e9:.3f}")
        if not trial.passed:
            lines = [c.verdict_text() for c in trial.failures()]
            if trial.stop_reason:
                lines.insert(0, f"supervisor stop: {trial.stop_reason}")
            if not trial.complete:
                lines.extend(trial.notes or ["trial incomplete in the recording"])
            first = lines[0] if lines else "failed"
            ET.SubElement(case, "failure",
                          message=first).text = "\n".join(lines)
        out = [c.verdict_text() + (f" ({c.source})" if c.source else "") for c in trial.criteria]
        ET.SubElement(case, "system-out").text = "\n".join(out)
    tree = ET.ElementTree(suite)
    ET.indent(tree)
    tree.write(path, encoding="utf-8", xml_declaration=True)
    return path


def write_report(result: SuiteResult, recording: Recording, out_dir: str | Path) -> dict[str, Path]:
    """Write report.md, trial_<name>.png and junit.xml into ``out_dir``; returns their paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files: dict[str, Path] = {}
    lines = [f"# rcbench report: suite `{result.suite_name}`", "",
             f"Recording: `{recording.path}`" + (" (**truncated**)" if result.truncated else ""), "",
             f"**Verdict: {'PASS' if result.passed else 'FAIL'}** — "
             f"{sum(t.passed for t in result.trials if not t.superseded)} of "
             f"{sum(not t.superseded for t in result.trials)} trials pass"
             + (f" ({sum(bool(t.superseded) for t in result.trials)} attempt(s) superseded after a platform "
                f"stall, shown below)" if any(t.superseded for t in result.trials) else "") + ".", ""]
    if result.warnings:
        lines += ["Warnings:", ""] + [f"- {w}" for w in result.warnings] + [""]
    lines += ["| trial | verdict | failing criteria | stop reason |", "|---|---|---|---|"]
    for t in result.trials:
        lines.append(f"| {t.name} | {_trial_state(t)} | {', '.join(c.name for c in t.failures()) or '—'} | "
                     f"{t.stop_reason or '—'} |")
    lines.append("")
    for t in result.trials:
        lines += [f"## Trial {t.name}", ""]
        if t.spec is not None:
            tr = t.spec.trapezoid
            lines += [f"{t.spec.description}. Trapezoid: v_peak {tr.v_peak_mps} m/s, rest {tr.rest_s} s, ramps "
                      f"{tr.ramp_up_s}/{tr.ramp_down_s} s, cruise {tr.cruise_s} s, duration {tr.duration_s} s.", ""]
        if t.stop_reason:
            lines += [f"**Stopped by the supervisor:** {t.stop_reason}", ""]
        for n in t.notes:
            lines += [f"_{n}_", ""]
        if t.criteria:
            lines += ["| criterion | measured | limit | unit | verdict | source | note |",
                      "|---|---|---|---|---|---|---|"]
            for c in t.criteria:
                lines.append(f"| {c.name} | {_fmt(c.measured)} | {_limit(c)} | {c.unit} | {_state(c.passed)} | "
                             f"{c.source} | {c.note} |")
            lines.append("")
        if t.signals.get("trial_time_s") is not None and len(t.signals["trial_time_s"]):
            png = plot_trial(t, out / f"trial_{t.name.replace('#', '_')}.png")
            files[f"png_{t.name}"] = png
            lines += [f"![trial {t.name}]({png.name})", ""]
    lines += ["## Timing and latency (whole recording)", "", "| quantity | n | p50 (ms) | p99 (ms) | max (ms) |",
              "|---|---|---|---|---|"]
    for name, st in result.timing.items():
        if "p50" in st:
            lines.append(f"| {name} | {st['n']} | {st['p50']:.4g} | {st['p99']:.4g} | {st['max']:.4g} |")
        else:
            lines.append(f"| {name} | {st.get('n', 0)} | | | |")
    lines.append("")
    md = out / "report.md"
    md.write_text("\n".join(lines), encoding="utf-8")
    files["report"] = md
    files["junit"] = write_junit(result, out / "junit.xml")
    return files
