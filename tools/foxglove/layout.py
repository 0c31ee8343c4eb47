"""The Foxglove layout of a trial (live or from its MCAP file) and of ``seeker sim --live``,
built with ``foxglove.layouts`` (the foxglove-sdk's layout model) and kept in the repository
as ``docs/foxglove-layout.json``.

Regenerate the file after changing a panel::

    .venv/bin/python -m tools.foxglove.layout > docs/foxglove-layout.json

Panels: the 3D view (path, coin, sensing disc and arm from ``/scene`` and ``/tf``, following
the ``base`` frame, seen from above), the speed along the path against the plan
(``/task``), the joint torques commanded and measured (``/joint_states``), the log
(``/log``), the raw CAN frames (``/can/raw``) and the simulator's state (``/sim/state``, only
in ``seeker sim --live``).
"""

from __future__ import annotations

import json
from typing import Any

#: the layout's file in the repository (relative to the repository root)
LAYOUT_PATH = "docs/foxglove-layout.json"


def build_layout() -> Any:
    """The layout as a ``foxglove.layouts.Layout``."""
    import foxglove.layouts as fl

    three_d = fl.ThreeDeePanel(
        title="arm, path, coin and sensing disc",
        config=fl.ThreeDeeConfig(
            follow_tf="base",
            camera_state=fl.ThreeDeeCameraState(
                distance=1.6, perspective=False, phi=0.0, target=(0.0, 0.4, 0.0)
            ),
            topics={"/scene": fl.BaseRendererSceneUpdateTopicSettings(visible=True)},
        ),
    )

    def series(value: str, label: str) -> Any:
        return fl.PlotSeries(value=value, label=label, enabled=True)

    speed = fl.PlotPanel(
        title="speed along the path: plan vs actual [m/s]",
        config=fl.PlotConfig(
            paths=[
                series("/task.speed_ref_mps", "planned"),
                series("/task.speed_act_mps", "actual"),
            ],
            show_legend=True,
        ),
    )
    torques = fl.PlotPanel(
        title="joint torques [N·m]",
        config=fl.PlotConfig(
            paths=[
                series("/joint_states.torque_cmd_nm[0]", "shoulder commanded"),
                series("/joint_states.torque_meas_nm[0]", "shoulder measured"),
                series("/joint_states.torque_cmd_nm[1]", "elbow commanded"),
                series("/joint_states.torque_meas_nm[1]", "elbow measured"),
            ],
            show_legend=True,
        ),
    )
    log = fl.LogPanel(title="log", config=fl.LogConfig(topic_to_render="/log"))
    can = fl.TablePanel(title="raw CAN frames", config=fl.TableConfig(topic_path="/can/raw"))
    sim_state = fl.RawMessagesPanel(
        title="simulator (seeker sim --live)",
        config=fl.RawMessagesConfig(topic_path="/sim/state"),
    )
    item = fl.SplitItem
    return fl.Layout(
        content=fl.SplitContainer(
            direction="row",
            items=[
                item(proportion=3, content=three_d),
                item(
                    proportion=2,
                    content=fl.SplitContainer(
                        direction="column",
                        items=[item(content=speed), item(content=torques), item(content=log)],
                    ),
                ),
                item(
                    proportion=2,
                    content=fl.SplitContainer(
                        direction="column",
                        items=[item(proportion=2, content=can), item(content=sim_state)],
                    ),
                ),
            ],
        )
    )


def layout_json() -> str:
    """The layout file's text (indented, ending in a newline)."""
    return json.dumps(json.loads(build_layout().to_json()), indent=2, ensure_ascii=False) + "\n"


if __name__ == "__main__":
    print(layout_json(), end="")
