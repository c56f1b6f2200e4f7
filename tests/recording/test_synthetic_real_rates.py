"""harness/recording/synthetic.py write_real_rate_run: the 1-hour analyze benchmark's file has every stream a
real suite records, at the real rates (bench/bench_analyze.py)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from mcap.reader import make_reader

from rcbench.harness.recording.reader import load_recording
from rcbench.harness.verdict.analysis import analyze
from rcbench.harness.recording.recorder import Recorder
from rcbench.harness.recording.schema import HARNESS_TOPICS
from rcbench.harness.verdict.suite import parse_suite
from rcbench.harness.recording.synthetic import StreamRates, suite_attachments, write_real_rate_run

SHORT_SUITE = Path(__file__).parents[1] / "data" / "short_suite.toml"


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    text = re.sub(r"^period_s\s*=\s*[0-9.]+", "period_s = 0.001", SHORT_SUITE.read_text(), flags=re.MULTILINE)
    suite = parse_suite(text)
    path = tmp_path_factory.mktemp("real_rates") / "run.mcap"
    with Recorder(path, None, {}, suite_attachments(suite), lossless=True) as rec:
        write_real_rate_run(rec, suite, repeat=2, gap_s=1.0)
    return path, suite


def _rates(path: Path) -> dict[str, float]:
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    st = summary.statistics
    span_s = (st.message_end_time - st.message_start_time) / 1e9
    return {summary.channels[cid].topic: n / span_s for cid, n in st.channel_message_counts.items()}


def test_every_stream_of_a_real_suite_at_its_rate(recording):
    path, suite = recording
    rates = _rates(path)
    r = StreamRates.real()
    expected = {
        "/control/cycle": 1 / suite.period_s, "/control/timing": 1 / suite.period_s,
        "/wire/udp/tx": 1 / suite.robot_command_period_s, "/emulator/iiwa/wire_rx": 1 / suite.robot_command_period_s,
        "/wire/can/tx": 1 / suite.crane_command_period_s, "/emulator/crane/wire_rx": 1 / suite.crane_command_period_s,
        "/wire/udp/rx": 1 / r.state_s, "/emulator/iiwa/wire_tx": 1 / r.state_s,
        "/wire/can/rx": 3 / r.plc_frames_s, "/emulator/crane/wire_tx": 3 / r.plc_frames_s,
        "/plant/contact_force": 1 / r.world_tick_s, "/emulator/iiwa/ee_position": 1 / r.world_tick_s,
        "/emulator/crane/trolley_position": 1 / r.world_tick_s,
        "/plant/truth": 1 / r.truth_s, "/emulator/crane/truth": 1 / r.truth_s,
        "/emulator/iiwa/truth": 1 / r.truth_s + 1 / r.state_s,
        "/emulator/iiwa/status": 1 / r.status_s, "/emulator/crane/status": 1 / r.status_s,
        "/emulator/plant/status": 1 / r.status_s,
    }
    for topic, hz in expected.items():
        assert rates.get(topic, 0.0) == pytest.approx(hz, rel=0.05), topic
    assert set(HARNESS_TOPICS) - {"/events"} <= set(rates)


def test_the_file_reads_and_judges_like_a_passing_suite(recording):
    path, suite = recording
    result = analyze(load_recording(path))
    assert len(result.trials) == 2 * len(suite.trials)          # each trial recorded twice
    assert result.passed, [c.verdict_text() for t in result.trials for c in t.criteria if c.passed is False]
