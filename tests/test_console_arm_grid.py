"""The arm grid of the Learning and Review screens: the bandit's cells laid out as its grid (v23 x v34
down, p3_y x p3_z across), every arm visible at 80x24, each cell's numbers those of its arm."""

from __future__ import annotations

import numpy as np
from textual.app import App

from console.components.arm_grid import ArmGrid, grid_layout
from console.components.arm_table import ArmRow
from console.testing import sync
from core.params import ParamSpace


def test_the_paper_space_is_a_4x4_grid_of_v23_v34_by_p3y_p3z():
    space = ParamSpace()
    layout = grid_layout(space)
    assert layout.row_axes == ("v23_max", "v34_max") and layout.col_axes == ("p3_y", "p3_z")
    assert layout.row_labels == ("v23- v34-", "v23- v34+", "v23+ v34-", "v23+ v34+")
    assert layout.col_labels == ("p3y- p3z-", "p3y- p3z+", "p3y+ p3z-", "p3y+ p3z+")
    assert sorted(layout.positions.values()) == [(r, c) for r in range(4) for c in range(4)]
    for arm in space.arms():  # each arm sits where its row and column labels say
        r, c = layout.positions[arm.index]
        assert arm.label(space) == f"{layout.row_labels[r]} {layout.col_labels[c]}"


def test_grids_too_wide_or_too_flat_for_a_terminal_fall_back_to_the_table():
    assert grid_layout(ParamSpace.paper(cells=3)) is None  # 9 columns
    assert grid_layout(ParamSpace.paper(cells={"v23_max": 2, "v34_max": 1, "p3_y": 1, "p3_z": 1})) is None
    three = grid_layout(ParamSpace.paper(cells={"v23_max": 3, "v34_max": 1, "p3_y": 2, "p3_z": 2}))
    assert three.row_labels == ("v230", "v231", "v232") and len(three.col_labels) == 4


class GridHost(App):
    def compose(self):
        yield ArmGrid(id="grid")


@sync
async def test_all_16_arms_show_their_numbers_at_80x24():
    space = ParamSpace()
    rng = np.random.default_rng(3)
    rows = [ArmRow(a.index, a.label(space), int(rng.integers(0, 9)), float(rng.uniform(0.2, 0.9)),
                   float(rng.uniform(0.01, 0.2)), float(rng.uniform(0.0, 0.2))) for a in space.arms()]

    app = GridHost()
    async with app.run_test(size=(80, 24)) as pilot:
        grid = app.query_one(ArmGrid)
        grid.set_arms(grid_layout(space), rows, best=9, threshold=0.015)
        await pilot.pause()
        assert grid.virtual_size.width <= 80 and grid.size.height >= grid.virtual_size.height  # no scrolling
        for r in rows:
            text = grid.cell_text(r.index)
            assert f"{r.mean * 100:4.1f}±{r.std * 100:.1f} n{r.n}" in text
            assert f"EI {r.ei * 100:.2f}%" in text
            assert text.startswith("★") == (r.index == 9)
        grid.set_arms(None, rows, best=9, threshold=0.015)
        await pilot.pause()
        assert grid.row_count == 0 and grid.cell_text(0) == ""


@sync
async def test_the_grid_never_narrows_as_its_numbers_lose_digits():
    space = ParamSpace()

    def rows(n: int, std: float) -> list[ArmRow]:
        return [ArmRow(a.index, a.label(space), n, 0.5, std, 0.01) for a in space.arms()]

    app = GridHost()
    async with app.run_test(size=(80, 24)) as pilot:
        grid = app.query_one(ArmGrid)
        layout = grid_layout(space)
        grid.set_arms(layout, rows(12, 0.15), best=0, threshold=0.015)  # "50.0±15.0 n12"
        await pilot.pause()
        wide = grid.virtual_size.width
        grid.set_arms(layout, rows(12, 0.05), best=0, threshold=0.015)  # "50.0±5.0 n12": a digit less
        await pilot.pause()
        assert grid.virtual_size.width == wide and "±5.0 n12" in grid.cell_text(3)
        grid.set_arms(layout, rows(123, 0.15), best=0, threshold=0.015)  # a digit more: wider
        await pilot.pause()
        assert grid.virtual_size.width > wide
