from textual.widgets import Label
from console.testing import sync, wait_until
from tests.test_console_ur5 import resting_emulator, replay_folder
from console.app import create_app
from textual.widgets import Input, Select

@sync
async def test_dbg(tmp_path):
    with resting_emulator() as emu:
        camera = replay_folder(tmp_path / "camera")
        app = create_app(robot="ur5", host=emu.host, camera=str(camera), db=str(tmp_path / "ur5.sqlite"), gripper="none")
        async with app.run_test(size=(100, 30)) as pilot:
            await pilot.press("n")
            screen = app.screen
            screen.query_one("#name", Input).value = "red-tshirt-7"
            screen.query_one("#category", Select).value = "tshirt"
            await pilot.pause()
            await pilot.press("ctrl+n")
            await wait_until(pilot, lambda: type(app.screen).__name__ == "CameraScreen", what="Camera & HSV")
            await pilot.press("ctrl+t")
            import asyncio
            t0=__import__("time").monotonic()
            for _ in range(400):
                await asyncio.sleep(0.25)
                w = app.screen.query_one("#camera-warning", Label).render(); st = app.screen.query_one("#camera-status", Label).render()
                if str(w) or "calibrated" == str(st): break
            print("T", __import__("time").monotonic()-t0, "WARN", str(w), "STATUS", str(st), app.ctl.calibration_problem())
