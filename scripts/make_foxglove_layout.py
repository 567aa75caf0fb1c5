#!/usr/bin/env python3
"""Writes tools/assets/foxglove-layout.json with Foxglove's own layout API (the `foxglove-sdk`
Python package's `foxglove.layouts`), so every panel and field is one Foxglove defines, then
turns it into the format the app's "Import from file" reads (the one its layouts export:
`configById` plus a mosaic of panel ids, as in the SDK's own example layouts):

    python3 -m venv /tmp/fg && /tmp/fg/bin/pip install foxglove-sdk
    /tmp/fg/bin/python scripts/make_foxglove_layout.py

The layout serves a running stack (`tactus view`) and the MCAP recordings alike: the channel
names are `tactus_record::channels` (a unit test of tactus-view checks every topic named here).
"""

import json
import pathlib

import foxglove.layouts as fl

LEFT = ["left_s0", "left_s1", "left_e0", "left_e1", "left_w0", "left_w1", "left_w2"]
RIGHT = [n.replace("left", "right") for n in LEFT]


def plot(title, series):
    return fl.PlotPanel(
        title=title,
        config=fl.PlotConfig(
            paths=[
                fl.PlotSeries(value=value, label=label, timestamp_method="receiveTime")
                for value, label in series
            ],
            show_legend=True,
            legend_display="floating",
            show_plot_values_in_legend=True,
            is_synced=True,
            x_axis_val="timestamp",
            following_view_width=20,
        ),
    )


baxter = fl.ThreeDeePanel(
    title="Baxter",
    config=fl.ThreeDeeConfig(
        follow_tf="base",
        follow_mode="follow-none",
        camera_state=fl.ThreeDeeCameraState(
            distance=3.2,
            perspective=True,
            phi=65,
            theta_offset=200,
            target_offset=[0.4, 0, 0.3],
        ),
        scene=fl.BaseRendererSceneSettings(
            mesh_up_axis="z_up",
            transforms=fl.BaseRendererTransforms(show_label=True, axis_size=0.15),
        ),
        layers={
            "grid": fl.BaseRendererGridLayerSettings(
                visible=True,
                instance_id="grid",
                layer_id="foxglove.Grid",
                label="Floor",
                order=1,
                frame_id="base",
                size=4,
                divisions=8,
                position=[0, 0, -0.93],
            ),
            # The robot: its URDF from the topic (live and in recordings alike), moved by the
            # joint states; collision shapes, since Baxter's visual meshes are not shipped.
            "baxter": fl.BaseRendererUrdfLayerSettings(
                visible=True,
                instance_id="baxter",
                layer_id="foxglove.Urdf",
                label="Baxter (URDF)",
                order=2,
                source_type="topic",
                topic="/robot_description",
                control_mode="jointStates",
                joint_states_topic="/joint_states",
                display_mode="collision",
                fallback_color="#c8102e",
                show_outlines=True,
                opacity=1,
            ),
        },
    ),
)

log = fl.LogPanel(
    title="Faults and goals",
    config=fl.LogConfig(topic_to_render="/tactus/log", min_log_level=1),
)

def split(direction, *items):
    """A split container of (proportion, content) items."""
    return fl.SplitContainer(
        direction=direction,
        items=[fl.SplitItem(proportion=p, content=c) for p, c in items],
    )


arms = split(
    "row",
    (1, plot("Left arm [rad]", [(f"/joint_states.position[{i}]", n) for i, n in enumerate(LEFT)])),
    (1, plot("Right arm [rad]", [(f"/joint_states.position[{i + 7}]", n) for i, n in enumerate(RIGHT)])),
)
beats = plot(
    "Beats: tempo and confidence",
    [("/tactus/beats.bpm", "tempo [BPM]"), ("/tactus/beats.confidence", "confidence")],
)
landing = plot(
    "Moves: landing error (arrival - beat) [ms]",
    [("/tactus/moves.landing_error_ms", "landing error [ms]")],
)
loops = plot(
    "Loops: lateness per 100 ms, missed ticks",
    [
        ('/tactus/loop{process=="sampler"}.lateness_us_max', "sampler max [us]"),
        ('/tactus/loop{process=="interp"}.lateness_us_max', "interp max [us]"),
        ('/tactus/loop{process=="robot"}.lateness_us_max', "robot max [us]"),
        ('/tactus/loop{process=="sampler"}.missed_ticks', "sampler missed"),
        ('/tactus/loop{process=="interp"}.missed_ticks', "interp missed"),
    ],
)
layout = fl.Layout(
    content=split(
        "row",
        (45, split("column", (70, baxter), (30, log))),
        (55, split("column", (40, arms), (20, beats), (40, split("row", (1, landing), (1, loops))))),
    )
)

# The app's panel ids of the API's panel types.
APP_PANEL = {"ThreeDee": "3D", "Plot": "Plot", "Log": "RosOut"}


def to_app(node, configs):
    """A panel's id (its config into `configs`), or a container as a binary mosaic tree."""
    if node["type"] == "panel":
        title = node.get("title", node["panelType"])
        slug = "".join(c if c.isalnum() else "-" for c in title.lower()).strip("-")[:24]
        panel_id = f"{APP_PANEL[node['panelType']]}!{slug}"
        config = dict(node["config"])
        config["foxglovePanelTitle"] = title
        configs[panel_id] = config
        return panel_id
    assert node["type"] == "split", node["type"]
    items = node["items"]
    if len(items) == 1:
        return to_app(items[0]["content"], configs)
    total = sum(i["proportion"] for i in items)
    rest = {"type": "split", "direction": node["direction"], "items": items[1:]}
    return {
        "direction": node["direction"],
        "first": to_app(items[0]["content"], configs),
        "second": to_app(rest, configs),
        "splitPercentage": round(100 * items[0]["proportion"] / total, 3),
    }


api = json.loads(layout.to_json())
configs = {}
tree = to_app(api["content"], configs)
app_layout = {
    "configById": configs,
    "globalVariables": {},
    "userNodes": {},
    "playbackConfig": {"speed": 1},
    "layout": tree,
}
out = pathlib.Path(__file__).resolve().parent.parent / "tools/assets/foxglove-layout.json"
# Indented, so that a change to the layout reads as a diff.
out.write_text(json.dumps(app_layout, indent=2, ensure_ascii=False) + "\n")
print(f"wrote {out}")
