"""The arms of the bandit, two ways: the grid (every arm at 80x24, the default) or the table (one row per
arm, sortable by eye; the only way when the grid is too wide).  Learning and Review both show it."""

from __future__ import annotations

from textual.app import ComposeResult
from textual.widgets import ContentSwitcher

from console.components.arm_grid import ArmGrid
from console.components.arm_table import ArmTable


class ArmsView(ContentSwitcher):
    def __init__(self, *, grid_id: str, table_id: str, id: str | None = None) -> None:
        super().__init__(initial=grid_id, id=id)
        self._grid_id, self._table_id = grid_id, table_id
        self._dashboard = None

    def compose(self) -> ComposeResult:
        yield ArmGrid(id=self._grid_id)
        yield ArmTable(id=self._table_id)

    @property
    def showing_grid(self) -> bool:
        return self.current == self._grid_id

    def show(self, dashboard) -> None:
        """Show a ``console.viewmodel.Dashboard``'s arms in the view on screen (the other one catches up
        when switched to)."""
        self._dashboard = dashboard
        if dashboard.grid is None and self.showing_grid:
            self.current = self._table_id  # a grid wider than the terminal: the table shows every arm
        if self.showing_grid:
            self.query_one(f"#{self._grid_id}", ArmGrid).set_arms(dashboard.grid, dashboard.arms,
                                                                  dashboard.best_arm, dashboard.ei_threshold)
        else:
            self.query_one(f"#{self._table_id}", ArmTable).set_arms(dashboard.arms, dashboard.best_arm,
                                                                    dashboard.ei_threshold)

    def toggle(self) -> bool:
        """Switch between grid and table; False (and no switch) when the grid cannot be shown."""
        if not self.showing_grid and (self._dashboard is None or self._dashboard.grid is None):
            return False
        self.current = self._table_id if self.showing_grid else self._grid_id
        if self._dashboard is not None:
            self.show(self._dashboard)
        return True
