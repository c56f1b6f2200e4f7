"""`analyze` of a 1-hour, 1 kHz recording (design.md §9: <= 30 s), a file like a real suite's.

Generates the file with the real Recorder, schemas and encodings (``write_real_rate_run`` in
harness/recording/synthetic.py): the shipped suite at period_s = 1 ms, its trials repeated for an hour
with 2 s between them, and every stream a real suite records at its real rate -- control cycle and
timing 1 kHz; pose commands 250 Hz with the iiwa's receive stamps; iiwa states every 37 ms (stock
profile) sent and received; CAN commands 100 Hz with the PLC's receive stamps; the PLC's status and
position frames 150 Hz sent and received; the world's contact force, the flange and the trolley 1 kHz;
plant, iiwa and crane truth 250 Hz; every emulator's status 5 Hz.  ``--compare REAL.mcap`` sets a real
suite recording's per-topic rates beside the file's.  Then times ``load_recording`` + ``analyze``.

    .venv/bin/python bench/bench_analyze.py [--hours 1.0] [--keep PATH] [--generate-only] [--compare REAL.mcap] [--json]

Baseline, same file and run: the ``mcap`` library's own reader (``make_reader(f).iter_messages()``)
merely iterating the messages of the topics ``analyze`` reads -- no decoding, no analysis -- to the
end of the file, or for at most ``--baseline-cap-s`` (300 s; then the figure is an extrapolation from
the share of the messages it got through, and says so).
"""

from __future__ import annotations

import argparse
import re
import sys
import tempfile
import time
from pathlib import Path

from rcbench.harness.verdict.analysis import analyze, read_for_analysis
from rcbench.harness.recording.recorder import Recorder
from rcbench.harness.verdict.suite import load_suite, parse_suite
from rcbench.harness.recording.synthetic import suite_attachments, write_real_rate_run

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _benchfig import BenchResult, Figure, MachineLoad, emit, log  # noqa: E402


GAP_S = 2.0          # between trials: the streams go on (a real suite moves and holds there)


def one_ms_suite():
    text, n = re.subn(r"^period_s\s*=\s*[0-9.eE+-]+", "period_s = 0.001", load_suite().source_text, flags=re.MULTILINE)
    if n != 1:
        raise ValueError("suite TOML: no top-level period_s line to replace")
    return parse_suite(text)


def generate(path: Path, hours: float) -> None:
    suite = one_ms_suite()
    one_pass_s = sum(t.trapezoid.duration_s + suite.period_s + GAP_S for t in suite.trials)
    repeat = max(1, round(hours * 3600 / one_pass_s))
    t0 = time.perf_counter()
    with Recorder(path, None, {}, suite_attachments(suite), lossless=True) as rec:
        write_real_rate_run(rec, suite, repeat=repeat, gap_s=GAP_S)
    log(f"generated {repeat} x {len(suite.trials)} trials = {repeat * one_pass_s / 3600:.2f} h at 1 kHz in "
        f"{time.perf_counter() - t0:.0f} s: {rec.stats.messages_written} messages, "
        f"{path.stat().st_size / 1e6:.0f} MB")


def topic_rates(path: Path) -> dict[str, float]:
    """Messages per second of each topic, over the file's span (from its summary)."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    st = summary.statistics
    span_s = max((st.message_end_time - st.message_start_time) / 1e9, 1e-9)
    return {summary.channels[cid].topic: n / span_s for cid, n in st.channel_message_counts.items()}


def compare_rates(synthetic: Path, real: Path) -> dict[str, dict[str, float | None]]:
    a, b = topic_rates(synthetic), topic_rates(real)
    return {t: {"synthetic_hz": a.get(t), "real_hz": b.get(t)} for t in sorted(set(a) | set(b))}


def mcap_reader_baseline(path: Path, cap_s: float) -> dict:
    """Iterate the analysed topics' messages with the mcap library's reader, for at most ``cap_s``."""
    from mcap.reader import make_reader

    from rcbench.harness.verdict.analysis import ANALYSIS_TOPICS

    with open(path, "rb") as f:
        reader = make_reader(f)
        stats = reader.get_summary().statistics
        channels = reader.get_summary().channels
        wanted = {cid for cid, c in channels.items() if c.topic in ANALYSIS_TOPICS}
        total = sum(n for cid, n in stats.channel_message_counts.items() if cid in wanted)
        n = 0
        t0 = time.perf_counter()
        elapsed = 0.0
        for _schema, _channel, _message in reader.iter_messages(topics=list(ANALYSIS_TOPICS)):
            n += 1
            if n % 10000 == 0:
                elapsed = time.perf_counter() - t0
                if elapsed >= cap_s:
                    break
        elapsed = time.perf_counter() - t0
    complete = n >= total
    return {"messages": n, "total": total, "elapsed_s": elapsed, "complete": complete,
            "estimate_s": elapsed if complete else elapsed * total / max(n, 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--keep", type=Path, default=None, help="generate into / reuse this file")
    ap.add_argument("--generate-only", action="store_true", help="only generate the --keep file (no timing)")
    ap.add_argument("--compare", type=Path, default=None, metavar="REAL.mcap",
                    help="a real suite recording: its per-topic rates beside the synthetic file's")
    ap.add_argument("--baseline-cap-s", type=float, default=300.0,
                    help="stop the baseline after this long and extrapolate, saying so (0: run it to the end)")
    ap.add_argument("--json", action="store_true", help="print the result as one JSON object on stdout")
    args = ap.parse_args()
    if args.generate_only and args.keep is None:
        ap.error("--generate-only needs --keep PATH")
    with tempfile.TemporaryDirectory() as d:
        path = args.keep or Path(d) / "hour.mcap"
        if not path.exists():
            generate(path, args.hours)
        if args.generate_only:
            return
        rates = topic_rates(path)
        compared = compare_rates(path, args.compare) if args.compare else None
        with MachineLoad() as load:
            t0 = time.perf_counter()
            rec = read_for_analysis(path)
            t1 = time.perf_counter()
            result = analyze(rec)
            t2 = time.perf_counter()
        n_cycles = len(rec.array("/control/cycle"))
        n_messages = sum(rec.counts.values())
        size_mb = path.stat().st_size / 1e6
        del rec
        base = mcap_reader_baseline(path, args.baseline_cap_s if args.baseline_cap_s else float("inf"))
    hours = n_cycles * 0.001 / 3600
    log(f"file {size_mb:.0f} MB, {n_messages} messages, {n_cycles} cycles, {len(result.trials)} trial segments")
    log(f"load_recording {t1 - t0:.1f} s + analyze {t2 - t1:.1f} s = {t2 - t0:.1f} s; verdict "
        f"{'PASS' if result.passed else 'FAIL'}; baseline {base}")
    if compared:
        for topic, r in compared.items():
            log(f"  {topic:40s} synthetic {r['synthetic_hz'] or 0:8.1f} Hz   real {r['real_hz'] or 0:8.1f} Hz")
    out = BenchResult("analyze", f".venv/bin/python bench/bench_analyze.py --hours {args.hours:g}",
                      details={"file_mb": size_mb, "messages": n_messages, "cycles": n_cycles,
                               "segments": len(result.trials), "load_s": t1 - t0, "analyze_s": t2 - t1,
                               "baseline": base, "rates_hz": rates, "compared_with_real": compared,
                               "machine_load": load.result})
    note = (f"{size_mb:.0f} MB, {n_messages / 1e6:.1f} M messages of {len(rates)} topics at a real suite's rates, "
            f"{n_cycles} cycles ({hours:.2f} h at 1 kHz): load {t1 - t0:.1f} s + analyze {t2 - t1:.1f} s; {load.text()}")
    label = ("mcap reader, iterate only, measured to the end" if base["complete"] else
             f"mcap reader, iterate only; EXTRAPOLATED from {base['messages']} of {base['total']} messages "
             f"in {base['elapsed_s']:.0f} s")
    out.add(Figure("analyze.hour_1khz_s", f"analyze a {hours:.2g} h, 1 kHz recording", t2 - t0, "s", 30.0,
                   target_source="design.md §9", baseline=base["estimate_s"], baseline_label=label, note=note))
    emit(out, args.json)


if __name__ == "__main__":
    main()
