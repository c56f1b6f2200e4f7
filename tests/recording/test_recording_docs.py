"""The README's topic table and the shipped Foxglove layout stay in step with the recording's topics."""

import importlib.util
import itertools
import json
import re
from pathlib import Path

import pytest

from rcbench.harness.recording import schema as rs
ROOT = Path(__file__).resolve().parents[2]


def _expand(name: str) -> list[str]:
    """``/emulator/{iiwa,crane}/x`` -> both names."""
    parts = re.split(r"\{([^}]*)\}", name)
    choices = [[p] if i % 2 == 0 else p.split(",") for i, p in enumerate(parts)]
    return ["".join(c) for c in itertools.product(*choices)]


def test_readme_lists_every_topic():
    text = (ROOT / "README.md").read_text()
    section = text.split("## The recording: topics, time, exports", 1)[1].split("\n## ", 1)[0]
    rows = [line for line in section.splitlines() if line.startswith("| `/")]
    listed = {name for row in rows for cell in [row.split(" | ")[0]]
              for code in re.findall(r"`([^`]+)`", cell) for name in _expand(code)}
    assert set(rs.TOPIC_BY_NAME) <= listed, sorted(set(rs.TOPIC_BY_NAME) - listed)
    assert listed <= set(rs.TOPIC_BY_NAME), sorted(listed - set(rs.TOPIC_BY_NAME))


def _panels(node):
    if node.get("type") == "panel":
        return [node]
    return [p for item in node.get("items", []) for p in _panels(item["content"])]


def test_foxglove_layout_refers_to_recorded_fields():
    layout = json.loads((ROOT / "docs" / "foxglove" / "rcbench.json").read_text())
    panels = _panels(layout["content"])
    assert {p["panelType"] for p in panels} >= {"Plot", "ThreeDee", "Log"}
    paths = [s["value"] for p in panels for s in p["config"].get("paths", [])]
    assert {"/control/cycle.v_xd_mps", "/control/cycle.force_N", "/control/cycle.v_c_mps"} <= set(paths)
    for value in paths:
        topic, field = value.split(".", 1)
        assert field in rs.TOPIC_BY_NAME[topic].layout.names, value
    for p in panels:
        for topic in [*p["config"].get("topics", {}), p["config"].get("topicToRender")]:
            assert topic is None or topic in rs.TOPIC_BY_NAME, topic


def test_foxglove_layout_is_what_its_generator_writes():
    pytest.importorskip("foxglove.layouts")
    spec = importlib.util.spec_from_file_location("make_layout", ROOT / "docs" / "foxglove" / "make_layout.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert module.render() == (ROOT / "docs" / "foxglove" / "rcbench.json").read_text()
