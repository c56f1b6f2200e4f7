"""The acceptance record of an analysed recording: ``report.html`` (one self-contained file, figures
embedded), ``report.md`` (with the figures as PNG files beside it) and ``junit.xml``.

Both reports open with where the verdict comes from — date and time, git revision, host, rcbench
version, bench target, the suite and its SHA-256 — then every attempt of every trial: its status, the
paper's Fig. 9 plots with the limit bands and the supervisor's stop marker, the latency and wake-error
histograms, and each criterion with its measured value, limit, kind and source.

``junit.xml`` (Ant JUnit schema): one test case per criterion per attempt, ``classname`` = the trial,
``name`` = ``"<criterion> (attempt k)"``.  A controller criterion that fails in a valid attempt is a
``<failure>``; a bench-conditions criterion that failed and made its attempt INVALID is an ``<error>``; a
criterion not measured (n/a), or a controller criterion of an INVALID attempt, is ``<skipped>``.
"""

from __future__ import annotations

import base64
import html
import re
import socket
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from rcbench.harness.verdict import figures
from rcbench.harness.recording.reader import Recording
from rcbench.harness.verdict.analysis import (AttemptStatus, CriterionKind, CriterionResult, SuiteResult, TrialResult,
                                              attached_suite, match_latency_ns)
from rcbench.harness.recording.provenance import UNKNOWN, rcbench_version, sha256_hex
from rcbench.harness.recording import schema as rs
BENCH_KIND = CriterionKind.BENCH.value
CONTROLLER_KIND = CriterionKind.CONTROLLER.value
EXIT_LABELS = {0: "PASS", 1: "FAIL", 3: "NO VALID ATTEMPT"}


# --- the verdict data model as the report shows it ---------------------------------------------------

@dataclass(frozen=True)
class Attempt:
    """One attempt of a trial as the report shows it."""

    trial: str
    attempt: int                    # 1-based; 0 = the trial never ran
    status: str                     # "PASS" | "FAIL" | "INVALID"
    result: TrialResult
    invalid_reasons: tuple[str, ...]

    @property
    def key(self) -> str:
        """A file-name-safe id: ``A`` for the first attempt, ``A_attempt2`` for later ones."""
        base = re.sub(r"[^A-Za-z0-9_.-]", "_", self.trial)
        return base if self.attempt <= 1 else f"{base}_attempt{self.attempt}"


def criterion_kind(c: CriterionResult) -> str:
    return c.kind.value


def attempts(result: SuiteResult) -> list[Attempt]:
    """Every attempt in the order run."""
    return [Attempt(t.name, t.attempt, t.status.value, t, tuple(t.invalid_reasons)) for t in result.trials]


def exit_code(result: SuiteResult) -> int:
    return result.exit_code()


# --- header ------------------------------------------------------------------------------------------

def header(result: SuiteResult, recording: Recording, now: datetime | None = None) -> dict[str, str]:
    """Where the verdict comes from, as label -> text (in display order)."""
    meta = recording.metadata
    now = now or datetime.now(timezone.utc)
    target = meta.get("target", {})
    if not target:
        target_text = "emulators" if recording.emulated else UNKNOWN
    elif target.get("emulated") == "True":
        target_text = f"emulators (profile {target.get('emulator_profile', '?')}) at robot {target.get('robot', '?')}, " \
                      f"CAN {target.get('crane_channel', '?')}"
    else:
        target_text = f"hardware: robot {target.get('robot', '?')}, PC {target.get('pc', '?')}, " \
                      f"CAN {target.get('crane_channel', '?')}"
    git = meta.get("git", {})
    revision = git.get("revision", UNKNOWN) or UNKNOWN
    if git.get("dirty") == "true":
        revision += " (uncommitted changes)"
    suite_raw = recording.attachments.get(rs.SUITE_ATTACHMENT)
    return {
        "report generated": now.strftime("%Y-%m-%d %H:%M:%S UTC"),
        "recording started": meta.get("recording", {}).get("start_utc", UNKNOWN),
        "git revision": revision,
        "host": meta.get("host", {}).get("hostname", UNKNOWN),
        "rcbench version": meta.get("versions", {}).get("rcbench", rcbench_version()),
        "report rcbench version": rcbench_version(),
        "target": target_text,
        "suite": result.suite_name,
        "suite SHA-256": sha256_hex(suite_raw) if suite_raw is not None else "no suite attached",
        "recording": str(recording.path) + (" (truncated)" if result.truncated else ""),
    }


# --- formatting --------------------------------------------------------------------------------------

_MD_SPECIAL = re.compile(r"([\\`*\[\]<>|~])|((?<!\w)_|_(?!\w))")


def md_escape(text: Any) -> str:
    """Text as one Markdown table cell or line, shown literally (``|`` does not split the cell); an
    underscore inside a word (``peak_force_N``) cannot start emphasis and stays as it is."""
    return _MD_SPECIAL.sub(lambda m: "\\" + m.group(0), str(text)).replace("\r", " ").replace("\n", " ")


def fmt_value(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.4g}"


def limit_text(c: CriterionResult) -> str:
    lim = f"[{c.limit[0]:g}, {c.limit[1]:g}]" if isinstance(c.limit, tuple) else f"{c.limit:g}"
    return f"{c.comparator} {lim}"


def criterion_state(c: CriterionResult) -> str:
    return "PASS" if c.passed else "n/a" if c.passed is None else "FAIL"


# --- figures -----------------------------------------------------------------------------------------

def _criterion(t: TrialResult, name: str) -> CriterionResult | None:
    return next((c for c in t.criteria if c.name == name), None)


def _upper_limit(c: CriterionResult | None) -> float | None:
    return None if c is None or isinstance(c.limit, tuple) or c.comparator != "<=" else float(c.limit)


def _stop_time_s(t: TrialResult, recording: Recording) -> float | None:
    """Trial time of the supervisor's stop: the first cycle with a stop code, else the trial's last cycle."""
    if not t.stop_reason:
        return None
    cyc = recording.array("/control/cycle")
    if len(cyc):
        sel = cyc[(cyc["t_ns"] >= t.t_start_ns) & (cyc["t_ns"] <= t.t_end_ns)]
        stopped = sel[sel["supervisor"] != 0]
        if len(stopped):
            return float(stopped["trial_time_s"][0])
    tt = t.signals.get("trial_time_s")
    return float(tt[-1]) if tt is not None and len(tt) else None


def plot_attempt(a: Attempt, recording: Recording, path: Path) -> Path:
    t = a.result
    m = t.model
    bands, hlines, markers = [], [], []
    v_lim = _upper_limit(_criterion(t, "velocity_error_rms_mps"))
    if m and v_lim is not None:
        bands.append(figures.Band(0, m["t_s"], m["v_xr_mps"] - v_lim, m["v_xr_mps"] + v_lim,
                                  f"model $v_{{x_r}}$ ± RMS limit {v_lim:g} m/s"))
    f_lim = _upper_limit(_criterion(t, "force_error_rms_N"))
    if m and f_lim is not None:
        bands.append(figures.Band(1, m["t_s"], m["force_N"] - f_lim, m["force_N"] + f_lim,
                                  f"model $F$ ± RMS limit {f_lim:g} N"))
    peak = _criterion(t, "peak_force_N")
    if peak is not None:
        bounds = peak.limit if isinstance(peak.limit, tuple) else (float(peak.limit),)
        hlines += [figures.HLine(1, y, f"peak force limit {limit_text(peak)} N" if k == 0 else "")
                   for k, y in enumerate(bounds)]
    stop_s = _stop_time_s(t, recording)
    if stop_s is not None:
        reason = t.stop_reason if len(t.stop_reason) <= 70 else t.stop_reason[:67] + "..."
        markers.append(figures.Marker(stop_s, f"stop: {reason}"))
    desc = t.spec.description if t.spec else ""
    title = f"trial {a.trial} attempt {a.attempt}: {desc} — {a.status}"
    return figures.trial_figure(title, t.signals.get("trial_time_s", np.zeros(0)), t.signals, path, model=m,
                                bands=bands, hlines=hlines, markers=markers)


def _match_window_ns(recording: Recording) -> int:
    try:
        suite = attached_suite(recording)
    except ValueError:
        suite = None
    return int((suite.analysis.latency_match_window_s if suite else 0.1) * 1e9)


def timing_samples_ms(t: TrialResult, recording: Recording) -> dict[str, np.ndarray]:
    """The attempt's wake errors and one-way latencies (ms) — what its p99 criteria summarise."""
    a, b = t.t_start_ns, t.t_end_ns
    tim = recording.array("/control/timing")
    tim = tim[(tim["wake_ns"] >= a) & (tim["wake_ns"] <= b)] if len(tim) else tim
    out = {"wake error": (tim["wake_ns"] - tim["scheduled_ns"]) / 1e6 if len(tim) else np.zeros(0)}
    window = _match_window_ns(recording)
    for label, tx_topic, rx_topic in (("UDP latency", "/wire/udp/tx", "/emulator/iiwa/wire_rx"),
                                      ("CAN latency", "/wire/can/tx", "/emulator/crane/wire_rx")):
        tx, rx = recording.array(tx_topic), recording.array(rx_topic)
        tx = tx[(tx["t_ns"] >= a) & (tx["t_ns"] <= b)] if len(tx) else tx
        if len(tx) and len(rx):
            lat = match_latency_ns(tx["t_ns"], tx["digest"], rx["t_ns"], rx["digest"], window)
            out[label] = lat[lat >= 0] / 1e6
        else:
            out[label] = np.zeros(0)
    return out


def plot_timing(a: Attempt, recording: Recording, path: Path) -> Path:
    samples = timing_samples_ms(a.result, recording)
    limits = {"wake error": "wake_error_p99_ms", "UDP latency": "udp_latency_p99_ms",
              "CAN latency": "can_latency_p99_ms"}
    panels = [(label, v, _upper_limit(_criterion(a.result, limits[label]))) for label, v in samples.items()]
    return figures.histogram_figure(f"trial {a.trial} attempt {a.attempt}: loop timing and latency", panels, path)


# --- Markdown and HTML -------------------------------------------------------------------------------

def _summary_rows(atts: list[Attempt]) -> list[list[str]]:
    rows = []
    for a in atts:
        failing = ", ".join(c.name for c in a.result.criteria if c.passed is False) or "—"
        rows.append([a.trial, str(a.attempt), a.status, failing, "; ".join(a.invalid_reasons) or "—",
                     a.result.stop_reason or "—"])
    return rows


SUMMARY_COLUMNS = ["trial", "attempt", "status", "failing criteria", "invalid because", "stop reason"]
CRITERIA_COLUMNS = ["criterion", "kind", "measured", "limit", "unit", "verdict", "source", "note"]
TIMING_COLUMNS = ["quantity", "n", "p50 (ms)", "p99 (ms)", "max (ms)"]


def _criteria_rows(t: TrialResult) -> list[list[str]]:
    return [[c.name, criterion_kind(c) or "—", fmt_value(c.measured), limit_text(c), c.unit, criterion_state(c),
             c.source, c.note] for c in t.criteria]


def _timing_rows(result: SuiteResult) -> list[list[str]]:
    rows = []
    for name, st in result.timing.items():
        if "p50" in st:
            rows.append([name, str(st["n"]), f"{st['p50']:.4g}", f"{st['p99']:.4g}", f"{st['max']:.4g}"])
        else:
            rows.append([name, str(st.get("n", 0)), "", "", ""])
    return rows


def _spec_text(t: TrialResult) -> str:
    if t.spec is None:
        return ""
    tr = t.spec.trapezoid
    return (f"{t.spec.description}. Trapezoid: v_peak {tr.v_peak_mps} m/s, rest {tr.rest_s} s, ramps "
            f"{tr.ramp_up_s}/{tr.ramp_down_s} s, cruise {tr.cruise_s} s, duration {tr.duration_s} s.")


def _md_table(columns: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(md_escape(c) for c in columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(md_escape(c) for c in row) + " |" for row in rows]
    return lines + [""]


def _verdict_line(result: SuiteResult, atts: list[Attempt]) -> str:
    code = exit_code(result)
    names = result.trial_names()
    passing = sum(result.verdict(n) is AttemptStatus.PASS for n in names)
    return (f"Verdict: {EXIT_LABELS.get(code, 'FAIL')} (exit code {code}) — {passing} of {len(names)} trials pass; "
            f"{len(atts)} attempt(s), {sum(a.status == 'INVALID' for a in atts)} invalid")


def write_markdown(result: SuiteResult, head: dict[str, str], atts: list[Attempt],
                   images: dict[str, list[Path]], path: Path) -> Path:
    lines = [f"# rcbench acceptance record: suite {md_escape(result.suite_name)}", ""]
    lines += [f"- **{md_escape(k)}:** {md_escape(v)}" for k, v in head.items()] + [""]
    lines += [f"**{md_escape(_verdict_line(result, atts))}**", ""]
    if result.warnings:
        lines += ["Warnings:", ""] + [f"- {md_escape(w)}" for w in result.warnings] + [""]
    lines += _md_table(SUMMARY_COLUMNS, _summary_rows(atts))
    for a in atts:
        t = a.result
        lines += [f"## Trial {md_escape(a.trial)}, attempt {a.attempt}: {a.status}", ""]
        if t.spec is not None:
            lines += [md_escape(_spec_text(t)), ""]
        if a.invalid_reasons:
            lines += [f"**Invalid (bench conditions):** {md_escape('; '.join(a.invalid_reasons))}", ""]
        if t.stop_reason:
            lines += [f"**Stopped by the supervisor:** {md_escape(t.stop_reason)}", ""]
        lines += [f"_{md_escape(n)}_" for n in t.notes] + ([""] if t.notes else [])
        if t.criteria:
            lines += _md_table(CRITERIA_COLUMNS, _criteria_rows(t))
        for img in images.get(a.key, []):
            lines += [f"![{md_escape(img.stem)}]({img.name})", ""]
    lines += ["## Timing and latency (whole recording)", ""] + _md_table(TIMING_COLUMNS, _timing_rows(result))
    path.write_text("\n".join(lines), encoding="utf-8")
    return path


_CSS = """body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222}
table{border-collapse:collapse;margin:.5em 0 1.2em}td,th{border:1px solid #ccc;padding:3px 8px;text-align:left;
font-size:13px;vertical-align:top}th{background:#f2f2f2}.PASS{color:#17803d;font-weight:600}
.FAIL{color:#c62828;font-weight:600}.INVALID{color:#b26a00;font-weight:600}img{max-width:100%}
dl{display:grid;grid-template-columns:max-content auto;gap:2px 14px}dt{font-weight:600}dd{margin:0}"""


def _html_table(columns: list[str], rows: list[list[str]], status_cols: tuple[int, ...] = ()) -> str:
    e = html.escape
    head = "".join(f"<th>{e(c)}</th>" for c in columns)
    body = []
    for row in rows:
        cells = []
        for i, cell in enumerate(row):
            cls = f' class="{e(cell)}"' if i in status_cols and cell in ("PASS", "FAIL", "INVALID") else ""
            cells.append(f"<td{cls}>{e(cell)}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    return f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"


def _img(path: Path) -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return f'<p><img alt="{html.escape(path.stem)}" src="data:image/png;base64,{data}"></p>'


def write_html(result: SuiteResult, head: dict[str, str], atts: list[Attempt], images: dict[str, list[Path]],
               path: Path) -> Path:
    """One self-contained file: styles inline, every figure a base64 data URI."""
    e = html.escape
    code = exit_code(result)
    parts = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
             f"<title>rcbench acceptance record: {e(result.suite_name)}</title><style>{_CSS}</style></head><body>",
             f"<h1>rcbench acceptance record: suite {e(result.suite_name)}</h1>",
             "<dl>" + "".join(f"<dt>{e(k)}</dt><dd>{e(v)}</dd>" for k, v in head.items()) + "</dl>",
             f'<p class="{e(EXIT_LABELS.get(code, "FAIL").split()[0])}">{e(_verdict_line(result, atts))}</p>']
    if result.warnings:
        parts.append("<ul>" + "".join(f"<li>{e(w)}</li>" for w in result.warnings) + "</ul>")
    parts.append(_html_table(SUMMARY_COLUMNS, _summary_rows(atts), status_cols=(2,)))
    for a in atts:
        t = a.result
        parts.append(f'<h2>Trial {e(a.trial)}, attempt {a.attempt}: <span class="{e(a.status)}">{e(a.status)}'
                     f"</span></h2>")
        if t.spec is not None:
            parts.append(f"<p>{e(_spec_text(t))}</p>")
        if a.invalid_reasons:
            parts.append(f"<p><b>Invalid (bench conditions):</b> {e('; '.join(a.invalid_reasons))}</p>")
        if t.stop_reason:
            parts.append(f"<p><b>Stopped by the supervisor:</b> {e(t.stop_reason)}</p>")
        parts += [f"<p><i>{e(n)}</i></p>" for n in t.notes]
        if t.criteria:
            parts.append(_html_table(CRITERIA_COLUMNS, _criteria_rows(t), status_cols=(5,)))
        parts += [_img(img) for img in images.get(a.key, [])]
    parts += ["<h2>Timing and latency (whole recording)</h2>", _html_table(TIMING_COLUMNS, _timing_rows(result)),
              "</body></html>"]
    path.write_text("\n".join(parts), encoding="utf-8")
    return path


# --- JUnit -------------------------------------------------------------------------------------------

def _case_outcome(a: Attempt, c: CriterionResult) -> tuple[str, str, str] | None:
    """(element, type, message) of a criterion's test case, or None if it passed."""
    text = c.verdict_text() + (f" (source: {c.source})" if c.source else "") + (f"; {c.note}" if c.note else "")
    kind = criterion_kind(c)
    if c.passed is None:
        return "skipped", "", text
    if c.passed:
        return None
    if a.status == "INVALID":
        if kind != CONTROLLER_KIND:
            return "error", kind or BENCH_KIND, text
        return "skipped", "", f"attempt invalid (bench conditions), not judged: {text}"
    return "failure", kind or CONTROLLER_KIND, text


def _junit_timestamp(recording: Recording) -> str:
    start = recording.metadata.get("recording", {}).get("start_utc", "")
    if re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ?", start):
        return start.rstrip("Z")
    return datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%S")


def write_junit(result: SuiteResult, recording: Recording, head: dict[str, str], atts: list[Attempt],
                path: Path) -> Path:
    cases: list[tuple[str, str, float, tuple[str, str, str] | None]] = []   # classname, name, time, outcome
    for a in atts:
        t = a.result
        duration = max(0, t.t_end_ns - t.t_start_ns) / 1e9
        own: list[tuple[str, tuple[str, str, str] | None]] = [
            (f"{c.name} (attempt {a.attempt})", _case_outcome(a, c)) for c in t.criteria]
        judged_fail = a.status == "FAIL" and not any(o and o[0] == "failure" for _, o in own)
        if not t.criteria or judged_fail:
            # the attempt's verdict has a reason no criterion carries (not run, cut off, incomplete)
            why = "; ".join([*(t.notes or []), *([f"supervisor stop: {t.stop_reason}"] if t.stop_reason else [])])
            element = "failure" if a.status == "FAIL" else "error" if a.status == "INVALID" else None
            own.append((f"trial verdict (attempt {a.attempt})",
                        None if element is None else (element, "trial", why or a.status)))
        share = duration / len(own) if own else 0.0
        cases += [(a.trial, name, share, outcome) for name, outcome in own]
    total = sum(c[2] for c in cases)
    suite = ET.Element("testsuite", {
        "name": f"rcbench.{result.suite_name}", "timestamp": _junit_timestamp(recording),
        "hostname": head.get("host", UNKNOWN) if head.get("host", UNKNOWN) != UNKNOWN else socket.gethostname(),
        "tests": str(len(cases)), "failures": str(sum(1 for c in cases if c[3] and c[3][0] == "failure")),
        "errors": str(sum(1 for c in cases if c[3] and c[3][0] == "error")),
        "skipped": str(sum(1 for c in cases if c[3] and c[3][0] == "skipped")), "time": f"{total:.3f}"})
    props = ET.SubElement(suite, "properties")
    for k, v in {**head, "exit code": str(exit_code(result))}.items():
        ET.SubElement(props, "property", name=k, value=v)
    for classname, name, share, outcome in cases:
        case = ET.SubElement(suite, "testcase", classname=classname, name=name, time=f"{share:.3f}")
        if outcome is not None:
            element, kind, message = outcome
            attrs = {"message": message} if element == "skipped" else {"message": message, "type": kind}
            ET.SubElement(case, element, attrs).text = message
    lines = [f"{a.trial} attempt {a.attempt}: {a.status}" for a in atts]
    for a in atts:
        lines += [f"{a.trial} attempt {a.attempt}: [{criterion_kind(c) or '-'}] {c.verdict_text()}"
                  + (f" (source: {c.source})" if c.source else "") for c in a.result.criteria]
    ET.SubElement(suite, "system-out").text = "\n".join(lines)
    ET.SubElement(suite, "system-err").text = "\n".join(result.warnings)
    tree = ET.ElementTree(suite)
    ET.indent(tree)
    tree.write(path, encoding="utf-8", xml_declaration=True)
    return path


# --- all of it ---------------------------------------------------------------------------------------

def write_report(result: SuiteResult, recording: Recording, out_dir: str | Path,
                 figures_on: bool = True) -> dict[str, Path]:
    """Write report.html, report.md (+ trial_*.png, timing_*.png unless ``figures_on`` is False) and
    junit.xml into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    head = header(result, recording)
    atts = attempts(result)
    files: dict[str, Path] = {}
    images: dict[str, list[Path]] = {}
    for a in atts:
        imgs = []
        if figures_on and a.result.signals.get("trial_time_s") is not None and len(a.result.signals["trial_time_s"]):
            imgs.append(plot_attempt(a, recording, out / f"trial_{a.key}.png"))
            imgs.append(plot_timing(a, recording, out / f"timing_{a.key}.png"))
        images[a.key] = imgs
        files.update({f"png_{p.stem}": p for p in imgs})
    files["report"] = write_markdown(result, head, atts, images, out / "report.md")
    files["html"] = write_html(result, head, atts, images, out / "report.html")
    files["junit"] = write_junit(result, recording, head, atts, out / "junit.xml")
    return files
