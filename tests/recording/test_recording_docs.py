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


def _mosaic_ids(node) -> list[str]:
    return [node] if isinstance(node, str) else _mosaic_ids(node["first"]) + _mosaic_ids(node["second"])


def _sdk_layout() -> list[tuple[str, dict]]:
    layout = json.loads((ROOT / "docs" / "foxglove" / "rcbench.json").read_text())
    return [(p["panelType"], p["config"]) for p in _panels(layout["content"])]


def _classic_layout() -> list[tuple[str, dict]]:
    """Lichtblick / Foxglove Studio 1.x: every id in the mosaic tree has its config, and nothing else."""
    layout = json.loads((ROOT / "docs" / "foxglove" / "rcbench-lichtblick.json").read_text())
    ids = _mosaic_ids(layout["layout"])
    assert sorted(ids) == sorted(layout["configById"]) and len(set(ids)) == len(ids)
    assert layout["playbackConfig"]["speed"] == 1
    return [(panel_id.split("!")[0], layout["configById"][panel_id]) for panel_id in ids]


@pytest.mark.parametrize("read, types", [(_sdk_layout, {"Plot", "ThreeDee", "Log"}),
                                         (_classic_layout, {"Plot", "3D", "RosOut"})], ids=["foxglove", "lichtblick"])
def test_foxglove_layout_refers_to_recorded_fields(read, types):
    panels = read()
    assert {kind for kind, _ in panels} >= types
    paths = [s["value"] for _, config in panels for s in config.get("paths", [])]
    assert {"/control/cycle.v_xd_mps", "/control/cycle.force_N", "/control/cycle.v_c_mps"} <= set(paths)
    for value in paths:
        topic, field = value.split(".", 1)
        assert field in rs.TOPIC_BY_NAME[topic].layout.names, value
    for _, config in panels:
        for topic in [*config.get("topics", {}), config.get("topicToRender")]:
            assert topic is None or topic in rs.TOPIC_BY_NAME, topic


def test_foxglove_layouts_are_what_their_generator_writes():
    pytest.importorskip("foxglove.layouts")
    spec = importlib.util.spec_from_file_location("make_layout", ROOT / "docs" / "foxglove" / "make_layout.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert module.render() == (ROOT / "docs" / "foxglove" / "rcbench.json").read_text()
    assert module.render_classic() == (ROOT / "docs" / "foxglove" / "rcbench-lichtblick.json").read_text()
