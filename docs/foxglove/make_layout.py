"""Writes the Foxglove layouts for rcbench recordings (and --live): run ``.venv/bin/python docs/foxglove/make_layout.py``.

- ``rcbench.json``: the layout in the Foxglove SDK's own layout types (``foxglove.layouts``), for the
  Foxglove app;
- ``rcbench-lichtblick.json``: the same layout in the format Lichtblick (the open-source fork of Foxglove
  Studio 1.87) and Foxglove Studio 1.x import -- ``configById`` and a react-mosaic ``layout`` tree; the panel
  configurations are the same objects.  The README's screenshot is this file opened in Lichtblick 1.19.

Left: the paper's Fig. 9 — robot velocity, contact force, crane velocity.  Right: the 3D scene (trolley,
rope, payload, flange, force arrow), the loop timing and positions, the event log (UTC)."""

from __future__ import annotations

from pathlib import Path

import foxglove.layouts as fl

OUT = Path(__file__).with_name("rcbench.json")
OUT_CLASSIC = Path(__file__).with_name("rcbench-lichtblick.json")
#: SDK panel types -> the panel ids of the classic format
CLASSIC_PANEL_TYPES = {"ThreeDee": "3D", "Log": "RosOut"}


def plot(title: str, y_label: str, *series: tuple[str, str, str]) -> fl.PlotPanel:
    return fl.PlotPanel(title=title, config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=value, label=label, color=color, enabled=True, timestamp_method="receiveTime")
               for value, label, color in series],
        show_legend=True, legend_display="floating", show_x_axis_labels=True, show_y_axis_labels=True,
        is_synced=True, x_axis_val="timestamp", y_axis_label=y_label))


def column(*panels, proportions=None) -> fl.SplitContainer:
    proportions = proportions or [1] * len(panels)
    return fl.SplitContainer(direction="column", items=[fl.SplitItem(proportion=p, content=c)
                                                        for p, c in zip(proportions, panels)])


def layout() -> fl.Layout:
    fig9 = column(
        plot("Fig. 9 (1): robot velocity", "m/s", ("/control/cycle.v_xd_mps", "v_xd desired", "#1f77b4"),
             ("/control/cycle.v_xr_mps", "v_xr measured", "#ff7f0e")),
        plot("Fig. 9 (2): contact force", "N", ("/control/cycle.force_N", "F (scheme)", "#2ca02c"),
             ("/control/cycle.force_filtered_N", "F filtered", "#98df8a"),
             ("/iiwa/state.scheme_Fx_N", "F from the iiwa state", "#7f7f7f")),
        plot("Fig. 9 (3): crane velocity", "m/s", ("/control/cycle.v_ac_mps", "v_ac admittance", "#d62728"),
             ("/control/cycle.v_ac_sent_mps", "v_ac sent", "#ff9896"),
             ("/control/cycle.v_c_mps", "v_c measured", "#9467bd")))
    scene = fl.ThreeDeePanel(title="3D: trolley, rope, payload, flange, force", config=fl.ThreeDeeConfig(
        follow_tf="world", follow_mode="follow-none",
        # small frame labels: at the default size "flange" and "payload" cover the trolley
        scene=fl.BaseRendererSceneSettings(transforms=fl.BaseRendererTransforms(label_size=0.05, axis_size=0.1)),
        camera_state=fl.ThreeDeeCameraState(distance=3.0, perspective=True, phi=70.0, theta_offset=20.0,
                                            # with follow-none the camera looks at target_offset (the
                                            # trolley's rail, 1 m up, above the payload), not at target
                                            target=(0.0, 0.0, 0.0), target_offset=(0.5, 0.0, 1.0),
                                            target_orientation=(0.0, 0.0, 0.0, 1.0), fovy=45.0, near=0.01,
                                            far=1000.0),
        topics={"/scene/entities": fl.BaseRendererSceneUpdateTopicSettings(visible=True)},
        layers={"grid": fl.BaseRendererGridLayerSettings()}))
    timing = plot("Control loop timing", "ns", ("/control/timing.compute_ns", "compute (wake -> sent)", "#1f77b4"),
                  ("/control/timing.cpu_ns", "CPU time", "#ff7f0e"))
    positions = plot("Positions", "m", ("/control/cycle.x_r_m", "x_r robot (FK)", "#1f77b4"),
                     ("/control/cycle.x_c_m", "x_c crane", "#d62728"),
                     ("/crane/truth.trolley_pos_m", "trolley (emulator truth)", "#9467bd"))
    events = fl.LogPanel(title="Events (UTC)", config=fl.LogConfig(topic_to_render="/log", min_log_level=1))
    right = column(scene, fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=1, content=column(timing, positions)),
        fl.SplitItem(proportion=1, content=events)]), proportions=[3, 2])
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=1, content=fig9), fl.SplitItem(proportion=1, content=right)]))


def render() -> str:
    import json

    return json.dumps(json.loads(layout().to_json()), indent=2) + "\n"


def render_classic() -> str:
    """The classic format: every panel's config under an id ``Type!rcbN``, the splits as a binary mosaic tree
    whose ``splitPercentage`` keeps the SDK's proportions."""
    import json

    config_by_id: dict[str, dict] = {}

    def node(content: dict):
        if content["type"] == "panel":
            panel_id = f"{CLASSIC_PANEL_TYPES.get(content['panelType'], content['panelType'])}!rcb{len(config_by_id) + 1}"
            config = dict(content.get("config", {}))
            if content.get("title"):                 # the title key of Foxglove Studio, and of Lichtblick
                config["foxglovePanelTitle"] = config["lichtblickPanelTitle"] = content["title"]
            config_by_id[panel_id] = config
            return panel_id
        return split(content["direction"], content["items"])

    def split(direction: str, items: list[dict]):
        if len(items) == 1:
            return node(items[0]["content"])
        total = sum(item.get("proportion", 1) for item in items)
        first = node(items[0]["content"])
        return {"direction": direction, "first": first, "second": split(direction, items[1:]),
                "splitPercentage": 100.0 * items[0].get("proportion", 1) / total}

    tree = node(json.loads(layout().to_json())["content"])
    return json.dumps({"configById": config_by_id, "globalVariables": {}, "userNodes": {},
                       "playbackConfig": {"speed": 1}, "layout": tree}, indent=2) + "\n"


if __name__ == "__main__":
    OUT.write_text(render())
    OUT_CLASSIC.write_text(render_classic())
    print(f"wrote {OUT}, {OUT_CLASSIC}")
