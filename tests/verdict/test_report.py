"""The acceptance record: report.html (self-contained), report.md (escaped), junit.xml (valid against the Ant
JUnit XSD, one test case per criterion per attempt), provenance and ``rcbench --version``."""

import base64
import dataclasses
import hashlib
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from rcbench.harness.recording.reader import load_recording
from rcbench.harness.verdict.analysis import AttemptStatus, analyze
from rcbench.harness.recording.provenance import git_revision, version_string
from rcbench.harness.recording.recorder import Recorder, default_metadata
from rcbench.harness.verdict.report import attempts, md_escape, write_junit, write_report, header
from rcbench.harness.verdict.suite import load_suite
from rcbench.harness.recording.synthetic import SyntheticOptions, suite_attachments, write_synthetic_run

XSD = Path(__file__).parents[1] / "data" / "JUnit.xsd"
STOP = "|F| = 130.2 N > 120 N"
TARGET = {"emulated": True, "robot": "127.0.0.1:30002", "pc": "127.0.0.1:30008", "crane_channel": "rcbench-test",
          "emulator_profile": "nominal"}


@pytest.fixture(scope="module")
def faulty(tmp_path_factory):
    suite = load_suite()
    path = tmp_path_factory.mktemp("faulty") / "run.mcap"
    opts = SyntheticOptions(udp_latency_ns=10_000_000, overrun_cycles=(100, 101, 500), stop_reason={"B": STOP})
    with Recorder(path, None, default_metadata({"target": TARGET}), suite_attachments(suite), lossless=True) as rec:
        write_synthetic_run(rec, suite, opts)
    rec = load_recording(path)
    return rec, analyze(rec)


@pytest.fixture(scope="module")
def report(faulty, tmp_path_factory):
    rec, result = faulty
    return write_report(result, rec, tmp_path_factory.mktemp("rep"))


def validate(xml_path: Path) -> None:
    """Against the Ant JUnit XSD: lxml if installed, else xmlschema."""
    try:
        from lxml import etree
    except ImportError:
        import xmlschema

        xmlschema.XMLSchema(str(XSD)).validate(str(xml_path))
        return
    schema = etree.XMLSchema(etree.parse(str(XSD)))
    doc = etree.parse(str(xml_path))
    assert schema.validate(doc), schema.error_log


def test_html_is_self_contained_with_every_figure(report):
    page = report["html"].read_text()
    images = re.findall(r'<img [^>]*src="([^"]+)"', page)
    pngs = sorted(p for k, p in report.items() if k.startswith("png_"))
    assert len(pngs) == 6 and len(images) == 6          # Fig. 9 + timing histograms for A, B, C
    assert all(src.startswith("data:image/png;base64,") for src in images)
    embedded = {base64.b64decode(src.split(",", 1)[1]) for src in images}
    assert embedded == {p.read_bytes() for p in pngs}
    assert not re.search(r'(href|src)="(?!data:)', page)    # nothing outside the file
    assert STOP.replace(">", "&gt;") in page


def test_header_names_where_the_verdict_comes_from(faulty, report):
    rec, result = faulty
    head = header(result, rec)
    assert head["suite SHA-256"] == hashlib.sha256(rec.attachments["suite.toml"]).hexdigest()
    assert head["git revision"].split()[0] == git_revision()[0]
    assert head["target"].startswith("emulators") and "rcbench-test" in head["target"]
    md, page = report["report"].read_text(), report["html"].read_text()
    for label in ("report generated", "git revision", "host", "rcbench version", "target", "suite SHA-256"):
        assert label in md and label in page
    assert head["suite SHA-256"] in md and head["suite SHA-256"] in page


def test_markdown_escapes_a_pipe_in_the_stop_reason(report):
    md = report["report"].read_text()
    row = next(line for line in md.splitlines() if line.startswith("| B | 1 |"))
    cells = re.split(r"(?<!\\)\|", row)[1:-1]
    assert len(cells) == 6 and cells[5].strip() == md_escape(STOP)
    assert md_escape("a|b*c_d _e_") == r"a\|b\*c_d \_e\_"


def test_junit_validates_one_case_per_criterion_per_attempt(faulty, report):
    rec, result = faulty
    validate(report["junit"])
    root = ET.parse(report["junit"]).getroot()
    assert root.tag == "testsuite" and root.get("hostname") and re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d",
                                                                            root.get("timestamp"))
    cases = list(root.iter("testcase"))
    assert len(cases) == sum(len(t.criteria) for t in result.trials) == int(root.get("tests"))
    assert {c.get("classname") for c in cases} == {"A", "B", "C"}
    udp = next(c for c in cases if c.get("classname") == "A" and c.get("name") == "udp_latency_p99_ms (attempt 1)")
    # the UDP latency is a bench condition: it made the attempt INVALID, an <error>, not a <failure>
    assert "measured 10 ms, limit <= 2 ms" in udp.find("error").get("message")
    props = {p.get("name"): p.get("value") for p in root.find("properties")}
    assert props["suite SHA-256"] == hashlib.sha256(rec.attachments["suite.toml"]).hexdigest()
    assert props["exit code"] == "3"
    assert int(root.get("failures")) == sum(c.find("failure") is not None for c in cases)


def test_junit_of_an_invalid_attempt_has_errors_for_its_bench_criteria(faulty, tmp_path):
    """The verdict data model (PLAN): an INVALID attempt's failed bench criteria are <error>s, its controller
    criteria are not judged (<skipped>); a valid re-run's controller failures are <failure>s."""
    rec, result = faulty
    first = result.trials[0]
    assert first.status is AttemptStatus.INVALID and first.attempt == 1
    second = dataclasses.replace(first, attempt=2, status=AttemptStatus.FAIL, invalid_reasons=[])
    both = dataclasses.replace(result, trials=[first, second])
    path = write_junit(both, rec, header(both, rec), attempts(both), tmp_path / "junit.xml")
    validate(path)
    cases = {(c.get("classname"), c.get("name")): c for c in ET.parse(path).getroot().iter("testcase")}
    assert cases[("A", "udp_latency_p99_ms (attempt 1)")].find("error").get("type") == "bench conditions"
    assert cases[("A", "loop_overruns (attempt 1)")].find("skipped") is not None     # not judged: INVALID
    assert cases[("A", "loop_overruns (attempt 2)")].find("failure").get("type") == "controllers"
    assert cases[("A", "peak_force_N (attempt 1)")].find("error") is None
    assert len(cases) == 2 * len(first.criteria)


def test_attempts_number_repeated_trials(faulty):
    _, result = faulty
    atts = attempts(result)
    assert [(a.trial, a.attempt) for a in atts] == [("A", 1), ("B", 1), ("C", 1)]
    assert [a.status for a in atts] == ["INVALID", "INVALID", "INVALID"]      # UDP latency: a bench condition


def test_version_and_revision(tmp_path):
    assert git_revision(tmp_path) == ("unknown", "unknown")           # not a git work tree
    assert re.fullmatch(r"rcbench \d+\.\d+\.\d+\S* \(git ([0-9a-f]{12}(-dirty)?|unknown)\)", version_string())
    out = subprocess.run([sys.executable, "-m", "rcbench", "--version"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.strip() == version_string()
