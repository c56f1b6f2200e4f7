"""`analyze` of a 1-hour, 1 kHz recording (SPEC 8: <= 30 s).

Generates the file with the real Recorder and schemas (harness/synthetic_recording.py: the suite's
trials repeated for an hour at period_s = 1 ms, with UDP command + state, CAN every 10 ms, emulator
receive stamps, plant truth, timing and cycle records), then times load_recording + analyze.

    .venv/bin/python bench/bench_analyze.py [--hours 1.0] [--keep PATH] [--json]

Baseline, same file and run: the ``mcap`` library's own reader (``make_reader(f).iter_messages()``)
merely iterating the messages of the topics ``analyze`` reads — no decoding, no analysis.  It is capped
at ``--baseline-cap-s`` seconds and extrapolated from the share of the file's messages it got through
(the file's summary gives the counts), which the figure's note says.
"""

from __future__ import annotations

import argparse
import re
import sys
import tempfile
import time
from pathlib import Path

from rcbench.harness.analysis import analyze, load_recording
from rcbench.harness.recorder import Recorder
from rcbench.harness.suite import load_suite, parse_suite
from rcbench.harness.synthetic_recording import SyntheticOptions, suite_attachments, write_synthetic_run

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _benchfig import BenchResult, Figure, emit, log  # noqa: E402


def generate(path: Path, hours: float) -> None:
    text = re.sub(r"^period_s = 0\.004", "period_s = 0.001", load_suite().source_text, flags=re.MULTILINE)
    suite = parse_suite(text)
    one_pass_s = sum(t.trapezoid.duration_s + 1.0 for t in suite.trials)
    repeat = max(1, round(hours * 3600 / one_pass_s))
    t0 = time.perf_counter()
    with Recorder(path, None, {}, suite_attachments(suite), lossless=True) as rec:
        write_synthetic_run(rec, suite, SyntheticOptions(), repeat=repeat)
    log(f"generated {repeat} x {len(suite.trials)} trials = {repeat * one_pass_s / 3600:.2f} h at 1 kHz in "
          f"{time.perf_counter() - t0:.0f} s: {rec.stats.messages_written} messages, "
          f"{path.stat().st_size / 1e6:.0f} MB")


def mcap_reader_baseline(path: Path, cap_s: float) -> dict:
    """Iterate the analysed topics' messages with the mcap library's reader, for at most ``cap_s``."""
    from mcap.reader import make_reader

    from rcbench.harness.analysis import ANALYSIS_TOPICS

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
    ap.add_argument("--baseline-cap-s", type=float, default=30.0, help="at most this long for the baseline")
    ap.add_argument("--json", action="store_true", help="print the result as one JSON object on stdout")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        path = args.keep or Path(d) / "hour.mcap"
        if not path.exists():
            generate(path, args.hours)
        t0 = time.perf_counter()
        rec = load_recording(path)
        t1 = time.perf_counter()
        result = analyze(rec)
        t2 = time.perf_counter()
        n_cycles = len(rec.array("/control/cycle"))
        size_mb = path.stat().st_size / 1e6
        del rec
        base = mcap_reader_baseline(path, args.baseline_cap_s) if args.baseline_cap_s > 0 else None
    hours = n_cycles * 0.001 / 3600
    log(f"file {size_mb:.0f} MB, {n_cycles} cycles, {len(result.trials)} trial segments")
    log(f"load_recording {t1 - t0:.1f} s + analyze {t2 - t1:.1f} s = {t2 - t0:.1f} s; verdict "
        f"{'PASS' if result.passed else 'FAIL'}; baseline {base}")
    out = BenchResult("analyze", f".venv/bin/python bench/bench_analyze.py --hours {args.hours:g}",
                      details={"file_mb": size_mb, "cycles": n_cycles, "segments": len(result.trials),
                               "load_s": t1 - t0, "analyze_s": t2 - t1, "baseline": base})
    note = f"{size_mb:.0f} MB, {n_cycles} cycles ({hours:.2f} h at 1 kHz): load {t1 - t0:.1f} s + analyze {t2 - t1:.1f} s"
    label = ""
    if base is not None:
        label = ("mcap reader, iterate only" if base["complete"] else
                 f"mcap reader, iterate only; extrapolated from {base['messages']} of {base['total']} messages")
    out.add(Figure("analyze.hour_1khz_s", f"analyze a {hours:.2g} h, 1 kHz recording", t2 - t0, "s", 30.0,
                   target_source="spec 8", baseline=None if base is None else base["estimate_s"],
                   baseline_label=label, note=note))
    emit(out, args.json)


if __name__ == "__main__":
    main()
