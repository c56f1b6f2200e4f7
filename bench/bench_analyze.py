"""`analyze` of a 1-hour, 1 kHz recording (SPEC 8: <= 30 s).

Generates the file with the real Recorder and schemas (harness/synthetic_recording.py: the suite's
trials repeated for an hour at period_s = 1 ms, with UDP command + state, CAN every 10 ms, emulator
receive stamps, plant truth, timing and cycle records), then times load_recording + analyze.

    .venv/bin/python bench/bench_analyze.py [--hours 1.0] [--keep PATH]
"""

from __future__ import annotations

import argparse
import re
import tempfile
import time
from pathlib import Path

from rcbench.harness.analysis import analyze, load_recording
from rcbench.harness.recorder import Recorder
from rcbench.harness.suite import load_suite, parse_suite
from rcbench.harness.synthetic_recording import SyntheticOptions, suite_attachments, write_synthetic_run


def generate(path: Path, hours: float) -> None:
    text = re.sub(r"^period_s = 0\.004", "period_s = 0.001", load_suite().source_text, flags=re.M)
    suite = parse_suite(text)
    one_pass_s = sum(t.trapezoid.duration_s + 1.0 for t in suite.trials)
    repeat = max(1, round(hours * 3600 / one_pass_s))
    t0 = time.perf_counter()
    with Recorder(path, None, {}, suite_attachments(suite), lossless=True) as rec:
        write_synthetic_run(rec, suite, SyntheticOptions(), repeat=repeat)
    print(f"generated {repeat} x {len(suite.trials)} trials = {repeat * one_pass_s / 3600:.2f} h at 1 kHz in "
          f"{time.perf_counter() - t0:.0f} s: {rec.stats.messages_written} messages, "
          f"{path.stat().st_size / 1e6:.0f} MB")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--keep", type=Path, default=None, help="generate into / reuse this file")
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
        print(f"file {path.stat().st_size / 1e6:.0f} MB, {n_cycles} cycles, {len(result.trials)} trial segments")
        print(f"load_recording {t1 - t0:.1f} s + analyze {t2 - t1:.1f} s = {t2 - t0:.1f} s "
              f"(SPEC 8 target <= 30 s: {'met' if t2 - t0 <= 30 else 'NOT met'}); verdict "
              f"{'PASS' if result.passed else 'FAIL'}")


if __name__ == "__main__":
    main()
