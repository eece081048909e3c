"""The console bench's measurement (``console.bench``) on the scripted test doubles: keys pressed while
trials stream and the arm table is rebuilt after each keep the cursor and repaint, and when the keys
cannot reach the widget measured the bench says why instead of waiting for a repaint that never comes."""

from __future__ import annotations

import random

import pytest

from console import bench
from console.app import create_app
from console.components.arm_table import ArmTable
from console.components.modals import ConfirmModal
from console.testing import (
    ScriptedExecutor,
    ScriptedSensor,
    drive_new_session,
    scripted_backend_factory,
    sync,
)


@sync
async def test_keys_while_the_table_is_rebuilt_repaint_and_a_dialog_over_it_is_named(tmp_path):
    factory = scripted_backend_factory(ScriptedExecutor(motion_s=0.02), ScriptedSensor())
    app = create_app(db=str(tmp_path / "console.sqlite"), config_overrides=bench.BENCH_SESSION,
                     backend_factory=factory)
    async with app.run_test(size=(100, 30)) as pilot:
        await drive_new_session(pilot, "towel-test")
        await pilot.press("g")
        table = app.screen.query_one("#arm-table", ArmTable)
        n0, shown0 = len(app.records), table.rows_shown
        samples = await bench._latencies(pilot, table, 11, random.Random(0))
        assert len(samples) == 11 and all(s > 0 for s in samples)
        assert len(app.records) - n0 >= 5, "trials must stream (and the table be rebuilt) between the keys"
        assert table.rows_shown != shown0 and table.cursor_row == 1  # down, up, ... down: on row 1
        assert app.robot_busy, "the bench's session must still be running"

        app.push_screen(ConfirmModal("A dialog", "over the table"))  # as the session's end or a failure
        await pilot.pause()
        with pytest.raises(RuntimeError, match=r"press 0: the keys cannot reach arm-table: the ConfirmModal "
                                               r"is showing \(session running, \d+ trials; last trial \d+"):
            await bench._latencies(pilot, table, 3, random.Random(0))
        await pilot.press("ctrl+x")
