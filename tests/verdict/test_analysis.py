"""Analysis of synthetic recordings with known metrics; truncated and non-MCAP files; the report."""

import json
from pathlib import Path

import numpy as np
import pytest

from rcbench.harness.recording.reader import RecordingError, load_recording
from rcbench.harness.verdict.analysis import AttemptStatus, analyze, attached_suite, match_latency_ns
from rcbench.harness.commands.analyze import add_arguments, run
from rcbench.harness.recording.recorder import Recorder
from rcbench.harness.verdict.suite import load_suite
from rcbench.harness.recording.synthetic import SyntheticOptions, model_peak, suite_attachments, write_synthetic_run


@pytest.fixture(scope="module")
def suite():
    return load_suite()


def _record(path, suite, opts=None, **kw):
    with Recorder(path, None, {}, suite_attachments(suite), lossless=True, **kw) as rec:
        write_synthetic_run(rec, suite, opts)
    return path


@pytest.fixture(scope="module")
def nominal(tmp_path_factory, suite):
    return _record(tmp_path_factory.mktemp("nominal") / "run.mcap", suite)


@pytest.fixture(scope="module")
def faulty(tmp_path_factory, suite):
    opts = SyntheticOptions(udp_latency_ns=10_000_000, overrun_cycles=(100, 101, 500), force_offset_N=2.0,
                            stop_reason={"B": "force limit 120 N exceeded"})
    return _record(tmp_path_factory.mktemp("faulty") / "run.mcap", suite, opts)


def _crit(result, trial, name):
    t = next(t for t in result.trials if t.name == trial)
    return next(c for c in t.criteria if c.name == name)


def test_model_run_passes_with_known_values(nominal, suite):
    rec = load_recording(nominal)
    assert not rec.truncated and rec.warnings == []
    res = analyze(rec)
    assert res.passed, [c.verdict_text() for t in res.trials for c in t.failures()]
    assert [t.name for t in res.trials] == ["A", "B", "C"]
    assert _crit(res, "A", "velocity_error_rms_mps").measured == pytest.approx(0.0, abs=1e-12)
    assert _crit(res, "A", "peak_force_N").measured == pytest.approx(model_peak(suite, "A"))
    # defaults of SyntheticOptions: 100 µs UDP, 150 µs CAN, 10 µs wake error, 30 (+5) µs send delay
    assert _crit(res, "B", "udp_latency_p99_ms").measured == pytest.approx(0.100)
    assert _crit(res, "B", "can_latency_p99_ms").measured == pytest.approx(0.150)
    assert _crit(res, "B", "force_to_crane_p99_ms").measured == pytest.approx(0.035 + 0.150)
    assert _crit(res, "C", "wake_error_p99_ms").measured == pytest.approx(0.010)
    assert _crit(res, "C", "state_jitter_p99_ms").measured == pytest.approx(0.0)
    assert _crit(res, "C", "loop_overruns").measured == 0


def test_injected_faults_are_measured_and_named(faulty, suite):
    res = analyze(load_recording(faulty))
    assert not res.passed
    udp = _crit(res, "A", "udp_latency_p99_ms")
    assert udp.measured == pytest.approx(10.0) and udp.passed is False and udp.limit == 2.0
    assert _crit(res, "A", "loop_overruns").measured == 3
    assert _crit(res, "A", "force_error_rms_N").measured == pytest.approx(2.0)
    b = next(t for t in res.trials if t.name == "B")
    assert b.stop_reason == "force limit 120 N exceeded" and not b.passed
    assert _crit(res, "B", "supervisor_stops").measured == 1
    assert "measured 10 ms, limit <= 2 ms" in udp.verdict_text()
    # the UDP latency is a bench condition: every attempt is invalid, its failed criteria still reported
    assert [t.status for t in res.trials] == [AttemptStatus.INVALID] * 3
    assert any("udp_latency_p99_ms" in r for r in res.trials[0].invalid_reasons)
    assert res.exit_code() == 3


def test_latency_matching_handles_repeats_and_loss():
    # the same payload sent three times (digest 7), the middle one lost
    tx_t = np.array([0, 1000, 2000]); tx_d = np.array([7, 7, 7], np.uint64)
    rx_t = np.array([150, 2150]); rx_d = np.array([7, 7], np.uint64)
    lat = match_latency_ns(tx_t, tx_d, rx_t, rx_d, window_ns=500)
    assert lat.tolist() == [150, -1, 150]      # the lost one is no match (next rx is 1150 ns away > window)


def _truncate(src, dst, fraction):
    data = src.read_bytes()
    dst.write_bytes(data[: int(len(data) * fraction)])
    return dst


@pytest.mark.parametrize("fraction", [0.02, 0.3, 0.6, 0.97])
def test_truncated_file_yields_what_it_holds(nominal, tmp_path, fraction):
    cut = _truncate(nominal, tmp_path / "cut.mcap", fraction)
    rec = load_recording(cut)
    assert rec.truncated and any("truncated" in w for w in rec.warnings)
    full = load_recording(nominal)
    n = len(rec.array("/control/cycle"))
    assert n <= len(full.array("/control/cycle"))
    # what was read is a prefix of the full recording
    assert np.array_equal(rec.array("/control/cycle"), full.array("/control/cycle")[:n])
    if attached_suite(rec) is not None:
        res = analyze(rec)
        assert res.truncated and not res.passed


def test_truncated_mid_trial_marks_trial_incomplete(nominal, tmp_path):
    cut = _truncate(nominal, tmp_path / "cut.mcap", 0.5)
    res = analyze(load_recording(cut))
    incomplete = [t for t in res.trials if not t.complete]
    assert incomplete and all(not t.passed for t in incomplete)


def test_not_mcap_is_a_clear_error(tmp_path):
    p = tmp_path / "x.mcap"
    p.write_bytes(b"PK\x03\x04 not an mcap")
    with pytest.raises(RecordingError, match="not an MCAP file"):
        load_recording(p)
    p.write_bytes(b"")
    with pytest.raises(RecordingError):
        load_recording(p)


def _cli(argv):
    import argparse

    p = argparse.ArgumentParser()
    add_arguments(p)
    return run(p.parse_args(argv))


def test_cli_exit_codes_json_and_compare(nominal, faulty, tmp_path, capsys):
    assert _cli([str(nominal), "--out", str(tmp_path / "a")]) == 0
    assert (tmp_path / "a" / "junit.xml").exists()
    capsys.readouterr()
    assert _cli([str(faulty), "--json", "--no-report"]) == 3       # every attempt invalid (UDP latency)
    body = json.loads(capsys.readouterr().out)
    assert body["passed"] is False and body["trials"][0]["criteria"]
    assert _cli([str(nominal), str(faulty), "--no-report"]) == 3
    assert "udp_latency_p99_ms" in capsys.readouterr().out
    bad = tmp_path / "bad.mcap"
    bad.write_text("hello")
    assert _cli([str(bad)]) == 2


def test_missing_suite_attachment_is_an_error(tmp_path, suite):
    path = tmp_path / "nosuite.mcap"
    with Recorder(path, None, {}, {}, lossless=True) as rec:
        rec.trial_start("A", {})
        rec.trial_end("A", {"stop_reason": None})
    with pytest.raises(RecordingError, match="no suite.toml attachment"):
        analyze(load_recording(path))
    assert analyze(load_recording(path), suite).trials      # an explicit suite works


def test_latency_matching_leaves_repeats_within_the_window_unmatched():
    # a held pose: digest 9 sent every 4 ms, the first lost; its "latency" would be the second's arrival
    ms = 1_000_000
    tx_t = np.array([0, 4 * ms, 8 * ms, 20 * ms]); tx_d = np.array([9, 9, 9, 5], np.uint64)
    rx_t = np.array([4 * ms + 50_000, 8 * ms + 60_000, 20 * ms + 70_000]); rx_d = np.array([9, 9, 5], np.uint64)
    lat = match_latency_ns(tx_t, tx_d, rx_t, rx_d, window_ns=100 * ms)
    assert lat.tolist() == [-1, -1, -1, 70_000]       # the repeats are ambiguous; the distinct one is matched


def test_cli_simulate_recording_and_missing_suite_say_what_to_do(tmp_path, suite, capsys):
    from rcbench.harness.commands import simulate
    sim = simulate.write_mcap(simulate.run_all(groups=("paper",)), tmp_path / "simulate.mcap", {})
    shipped = Path(__file__).resolve().parents[2] / "harness" / "suites" / "paper_experiment.toml"
    for extra in ([], ["--suite", str(shipped)]):
        assert _cli([str(sim), "--no-report", *extra]) == 2
        err = capsys.readouterr().err
        assert "no trial records in" in err and "rcbench simulate" in err and "INVALID" not in err
    path = tmp_path / "nosuite.mcap"
    with Recorder(path, None, {}, {}, lossless=True) as rec:
        rec.trial_start("A", {})
        rec.trial_end("A", {"stop_reason": None})
    assert _cli([str(path), "--no-report"]) == 2
    assert "no suite.toml attachment" in (err := capsys.readouterr().err) and "--suite FILE" in err


def test_cli_same_file_twice_keys_json_by_run(nominal, capsys):
    assert _cli([str(nominal), str(nominal.parent / "." / nominal.name), "--json", "--no-report"]) == 0
    body = json.loads(capsys.readouterr().out)
    assert list(body) == ["run1", "run2"]
    assert body["run1"]["path"] == str(nominal) and body["run2"]["trials"] == body["run1"]["trials"]


def test_comparison_table_keeps_what_only_run_2_has():
    from types import SimpleNamespace as NS

    from rich.console import Console

    from rcbench.harness.commands.analyze import comparison_table

    def crit(name, measured):
        return NS(name=name, measured=measured, limit=1.0, comparator="<=", passed=True)

    a = NS(trials=[NS(name="A", criteria=[crit("peak_force_N", 0.5)])])
    b = NS(trials=[NS(name="A", criteria=[crit("peak_force_N", 0.25), crit("only_in_b_crit", 0.75)]),
                   NS(name="Z_only_in_b", criteria=[crit("peak_force_N", 0.125)])])
    console = Console(width=300, record=True)
    console.print(comparison_table(a, b, "a.mcap", "b.mcap"))
    text = console.export_text()
    rows = [line for line in text.splitlines() if "peak_force_N" in line or "only_in_b" in line]
    assert len(rows) == 3
    assert "only_in_b_crit" in text and "Z_only_in_b" in text and "0.125 PASS" in text and "-0.25" in text
    assert "—" in next(line for line in rows if "Z_only_in_b" in line)       # run 1 has no such trial


def test_cli_out_that_is_a_file_is_refused_before_any_work(nominal, faulty, tmp_path, capsys):
    f = tmp_path / "afile"
    f.write_text("")
    for argv in ([str(nominal)], [str(nominal), str(faulty)]):
        with pytest.raises(ValueError, match=r"--out: .*afile is a file; give a folder"):
            _cli([*argv, "--out", str(f)])
    with pytest.raises(ValueError, match="is a file; give a folder"):
        _cli([str(tmp_path / "missing.mcap"), "--out", str(f / "sub")])     # checked before the file is read


def test_a_statistic_of_no_samples_is_na_where_the_stream_was_recorded_and_a_failure_where_it_was_not():
    """A trial stopped in its first cycles (5 commands, none matched yet) has no figure for a bench
    condition: n/a, not a failure that would make the attempt INVALID; a stream missing from the file is
    not measured, and fails."""
    from rcbench.harness.verdict.analysis import _criterion, _p99_ms
    from rcbench.harness.verdict.suite import Limit

    limit = Limit(max=2.0, source="test")
    short = _p99_ms(np.zeros(0), 100, "0 of 5 commands matched", stream_recorded=True)
    assert short == (None, "n/a: too few samples (n = 0 < 100); 0 of 5 commands matched")
    assert _criterion("udp_latency_p99_ms", *short[:1], limit, short[1]).passed is None
    missing = _p99_ms(np.zeros(0), 100, "", stream_recorded=False)
    assert _criterion("udp_latency_p99_ms", missing[0], limit, missing[1]).passed is False
