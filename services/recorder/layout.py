"""The Foxglove layout of a recording or of the live view: ``python -m services.recorder.layout``.

Writes ``docs/foxglove-layout.json`` (the Foxglove SDK's layout format, `foxglove.layouts`)
from the recorder's own topic names, so the layout names what the recorder writes. Left, a
3D panel in the ``world`` frame seen from above: Phi_c as a coloured grid under the driven
path, the coarse plan, the camera's planned rays, detections, the regions of interest and the
rover's frames. Right, top to bottom: the camera, Phi_f of the current sweep, images and
detections over mission time, the services' logs. Import it in the Foxglove app (Layouts ->
Import from file), then open ``mission.mcap`` or connect to ``ws://127.0.0.1:8765``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import foxglove.layouts as fl

from services.recorder.recording import TOPICS
from services.recorder.views import WORLD

OUT = Path(__file__).resolve().parents[2] / "docs" / "foxglove-layout.json"


def layout() -> fl.Layout:
    scene = {
        TOPICS[name]: fl.BaseRendererSceneUpdateTopicSettings(visible=True)
        for name in ("path", "coarse_plan", "fine_plan", "detections", "regions")
    }
    three_d = fl.ThreeDeePanel(
        title="rover, Phi_c, path, plans, detections",
        config=fl.ThreeDeeConfig(
            follow_tf=WORLD,
            fixed_frame=WORLD,
            follow_mode="follow-none",
            camera_state=fl.ThreeDeeCameraState(
                perspective=False, distance=140.0, target_offset=(50.0, 50.0, 0.0)
            ),
            topics={
                TOPICS["phi_c"]: fl.BaseRendererGridTopicSettings(
                    visible=True, color_mode="colormap", color_map="turbo", color_field="phi",
                    explicit_alpha=0.9, draw_behind=True,
                ),
                **scene,
                TOPICS["image"]: fl.BaseRendererImageTopicSettings(
                    visible=True, camera_info_topic=TOPICS["calibration"], distance=1.5
                ),
            },
            layers={"grid": fl.BaseRendererGridLayerSettings(visible=False)},
        ),
    )
    camera = fl.ImagePanel(
        title="camera",
        config=fl.ImageConfig(
            image_mode=fl.ImageModeConfig(
                image_topic=TOPICS["image"], calibration_topic=TOPICS["calibration"]
            )
        ),
    )
    phi_f = fl.ImagePanel(
        title="Phi_f of the sweep (log scale; left = rover's left, up = up)",
        config=fl.ImageConfig(image_mode=fl.ImageModeConfig(image_topic=TOPICS["phi_f"])),
    )
    plot = fl.PlotPanel(
        title="images and detections",
        config=fl.PlotConfig(
            paths=[
                fl.PlotSeries(value=f"{TOPICS['status']}.images", label="images"),
                fl.PlotSeries(value=f"{TOPICS['status']}.detections", label="detections"),
            ],
            show_legend=True,
        ),
    )
    logs = fl.LogPanel(title="service logs", config=fl.LogConfig(topic_to_render=TOPICS["logs"]))
    right = fl.SplitContainer(
        direction="column",
        items=[
            fl.SplitItem(proportion=1.2, content=camera),
            fl.SplitItem(proportion=1.0, content=phi_f),
            fl.SplitItem(proportion=0.8, content=plot),
            fl.SplitItem(proportion=1.0, content=logs),
        ],
    )
    return fl.Layout(
        content=fl.SplitContainer(
            direction="row",
            items=[fl.SplitItem(proportion=1.6, content=three_d),
                   fl.SplitItem(proportion=1.0, content=right)],
        )
    )


def render() -> str:
    return layout().to_json() + "\n"


def main() -> int:
    OUT.write_text(render())
    print(f"wrote {OUT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
