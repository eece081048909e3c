"""The event log's and the coverage plot's styles, looked up once and kept: they still follow the
focus and the theme."""

from __future__ import annotations

from textual.app import App

from console.components.event_log import EventLogView
from console.components.plots import CoveragePlot, PlotPoint
from console.testing import sync


@sync
async def test_the_event_log_and_the_plot_follow_focus_and_theme():
    class Host(App):
        AUTO_FOCUS = None

        def compose(self):
            yield EventLogView(id="log")
            yield CoveragePlot(id="plot")

    app = Host()
    async with app.run_test(size=(60, 20)) as pilot:
        log, plot = app.query_one(EventLogView), app.query_one(CoveragePlot)
        for i in range(8):
            log.write(f"line {i}")
        plot.set_points([PlotPoint(0.5, "mab"), PlotPoint(0.7, "mab")])
        await pilot.pause()

        def background(widget, y=0):
            return widget.render_line(y)._segments[0].style.bgcolor

        blurred, plotted = background(log), background(plot)
        log.focus()
        await pilot.pause()
        assert background(log) != blurred  # :focus tints the box
        await pilot.press("up")  # paged back: the last line says so, in its own style
        await pilot.pause()
        note = log.render_line(log.size.height - 1)
        assert "1 newer line" in note.text and note._segments[0].style.italic
        focused = background(log)
        app.theme = "textual-light"
        await pilot.pause()
        assert background(log) != focused and background(plot) != plotted
