"""What the end-to-end tests may conclude from a run's attempts (the verdict data model, issue 8).

An attempt whose bench conditions failed is INVALID and the harness runs the trial again (up to three
attempts).  A test accepts an INVALID attempt only where the bench witness measured interference (steal,
run-queue wait of a bench process, late canaries) or the loop itself woke late from its sleeps (see
:data:`WITNESS_CRITERIA`); it then asserts its claim on the valid attempt that
decided the trial.  No valid attempt at all is no evidence for the claim either way: the test is
*inconclusive* and skips, naming the witness's figures (``pytest -ra`` lists them) -- the same rule as
the main job's exit 3.  It still fails if any attempt was INVALID without the witness's evidence.
"""

from __future__ import annotations

import subprocess
import time
from pathlib import Path

import pytest

from rcbench.harness.recording.reader import load_recording

#: The bench conditions whose failure is the platform's by construction: the witness's three figures, and
#: the loop's own wake error -- a sleeping thread woken late (measured 2026-12-22: two consecutive fault
#: runs at p99 53 µs, every other run that hour 0.2 µs, no steal tick, no late canary); nothing the
#: controllers compute can delay the wake-up of a thread that is asleep.
WITNESS_CRITERIA = ("witness_steal_ms", "witness_runqueue_ms", "witness_canary_ms", "wake_error_p99_ms")


def attempts(result: dict, trial: str) -> list[dict]:
    """Every attempt of ``trial`` in the analysis JSON (``rcbench analyze --json``), in order."""
    return [t for t in result["trials"] if t["name"] == trial and t.get("attempt", 1) >= 1]


def witness_interference(attempt: dict) -> list[str]:
    """The witness criteria ``attempt`` failed (the platform's or the bench's own interference), as text."""
    return [f"{c['name']} measured {c['measured']:g} ms, limit {c['limit']:g} ms" for c in attempt["criteria"]
            if c["name"] in WITNESS_CRITERIA and c["passed"] is False]


def skip_if_witnessed(attempt: dict, what: str) -> None:
    """Inconclusive (skip) if ``what`` -- an outcome other than the claimed one -- happened in an attempt
    where the witness measured interference: a stall is no evidence for or against the claim.  Returns
    (and the test goes on to assert) when the witness measured none."""
    reasons = witness_interference(attempt)
    if reasons:
        pytest.skip(f"inconclusive: {what}, in attempt {attempt.get('attempt')} where the bench witness measured "
                    f"interference: {'; '.join(reasons)}")


def failed_bench_conditions(attempt: dict) -> set[str]:
    return {c["name"] for c in attempt["criteria"] if c.get("kind") == "bench conditions" and c["passed"] is False}


def assert_invalid_only_by_the_witness(attempt: dict, explained: tuple[str, ...] = ()) -> None:
    """An INVALID attempt: by interference the witness measured, or only by the bench conditions that the
    test's injected fault breaks on purpose (``explained``, e.g. the command latency under a UDP delay)."""
    failed = failed_bench_conditions(attempt)
    assert failed & set(WITNESS_CRITERIA) or (failed and failed <= set(explained)), (
        f"attempt {attempt['attempt']} INVALID without interference the witness measured"
        + (f" or the injected fault explains ({', '.join(explained)})" if explained else "")
        + f": {attempt['invalid_reasons']}")


def deciding_attempt(result: dict, trial: str, explained: tuple[str, ...] = ()) -> dict:
    """The attempt that decided ``trial``: the valid one, or one INVALID only by the bench conditions the
    injected fault explains (the test's claim is about that fault); every attempt before it INVALID by
    the witness's evidence or the fault."""
    runs = attempts(result, trial)
    assert runs, f"no attempt of trial {trial!r}: {result.get('warnings')}"
    for a in runs:
        if a["status"] == "INVALID":
            assert_invalid_only_by_the_witness(a, explained)
    last = runs[-1]
    if last["status"] == "INVALID" and failed_bench_conditions(last) <= set(explained):
        return last
    if last["status"] == "INVALID":
        pytest.skip(f"inconclusive: no valid attempt of trial {trial!r} in {len(runs)}, the bench could not judge "
                    f"the claim; last attempt invalid because {'; '.join(last['invalid_reasons'])}")
    return last


def wait_for_trial_start(path: Path, timeout_s: float, starts: int = 1, proc: subprocess.Popen | None = None) -> bool:
    """Until the recording ``rcbench trials`` is writing holds ``starts`` trial start records (True), or
    ``proc`` ended without them (False); TimeoutError after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.exists():
            try:        # still being written (a chunk lands at least every 0.5 s): it is "truncated", quietly
                records = load_recording(path, topics=("/trial",), log_warnings=False).trial_records()
                if sum(r.get("kind") == "start" for r in records) >= starts:
                    return True
            except Exception:       # noqa: BLE001, S110 - not even a header yet: try again
                pass
        if proc is not None and proc.poll() is not None:
            return False
        time.sleep(0.1)
    raise TimeoutError(f"no trial started in {path} within {timeout_s} s")
