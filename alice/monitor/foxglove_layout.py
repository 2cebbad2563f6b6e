"""The Foxglove layout for one robot's channels, built with foxglove-sdk's layout types.

``docs/foxglove/alice-layout.json`` is this layout for the default robot id ``alice2``
(a test keeps the two equal); ``alice monitor --foxglove-layout FILE --robot ID`` writes it
for another robot. Panels: the Image panel on the camera with the target annotations; a
Plot of the tracking error (offset x, y) and the servo cycle lateness; a Plot of each
episode's RMS error, ν̄ and α_eff; Raw Messages of the health record.
"""

from __future__ import annotations

from alice.monitor.channels import topic


def layout_json(robot_id: str) -> str:
    """The layout as Foxglove's JSON (import it with *Layouts → Import from file*)."""
    import foxglove.layouts as fl

    def t(suffix: str) -> str:
        return topic(robot_id, suffix)

    image = fl.ImagePanel(
        title=f"{robot_id} camera",
        config=fl.ImageConfig(
            image_mode=fl.ImageModeConfig(
                image_topic=t("frame"),
                annotations={t("frame/annotations"): fl.ImageAnnotationSettings(visible=True)},
            )
        ),
    )
    tracking = fl.PlotPanel(
        title="tracking error and servo lateness",
        config=fl.PlotConfig(
            paths=[
                fl.PlotSeries(value=f"{t('state')}.offset_x_px", label="offset x (px)"),
                fl.PlotSeries(value=f"{t('state')}.offset_y_px", label="offset y (px)"),
                fl.PlotSeries(
                    value=f"{t('state')}.timing.cycle_lateness_ms", label="servo lateness (ms)"
                ),
            ],
            show_legend=True,
            following_view_width=60.0,
        ),
    )
    episodes = fl.PlotPanel(
        title="episodes: RMS error, ν̄, α_eff",
        config=fl.PlotConfig(
            paths=[
                fl.PlotSeries(value=f"{t('episode')}.rms_error_px", label="RMS error (px)"),
                fl.PlotSeries(value=f"{t('episode')}.nu_bar", label="ν̄", use_right_y_axis=True),
                fl.PlotSeries(
                    value=f"{t('episode')}.alpha_eff", label="α_eff", use_right_y_axis=True
                ),
            ],
            show_legend=True,
        ),
    )
    health = fl.RawMessagesPanel(
        title="health", config=fl.RawMessagesConfig(topic_path=t("health"))
    )
    right = fl.SplitContainer(
        direction="column",
        items=[fl.SplitItem(content=tracking), fl.SplitItem(content=episodes)],
    )
    content = fl.SplitContainer(
        direction="row",
        items=[
            fl.SplitItem(proportion=3, content=image),
            fl.SplitItem(proportion=3, content=right),
            fl.SplitItem(proportion=2, content=health),
        ],
    )
    return fl.Layout(content=content).to_json()
