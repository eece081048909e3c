"""console.calibration.CalibrationBench without a console: what a garment change resets."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from console.calibration import CalibrationBench
from vision.table import TableRegion


def _backend():
    frame = np.zeros((120, 160, 3), np.uint8)
    frame[40:80, 50:110] = (40, 40, 200)  # a red garment on a black table
    return SimpleNamespace(source=SimpleNamespace(read=lambda timeout_s: frame.copy()), flat_frame=None,
                           default_region=lambda size: TableRegion.rectangle(10, 10, 150, 110, size))


def test_a_new_garment_gets_the_default_region_back_on_the_next_frame():
    """A garment change clears the region; the next preview, with a frame of the same size as before,
    must set the default region again (it raised AttributeError on ``None.polygon_px``)."""
    bench = CalibrationBench(_backend)
    bench.reset("towel-test")
    first = bench.preview()
    assert bench.region is not None and first.frame.shape == (120, 160, 3)
    bench.reset("tshirt-test")
    assert bench.region is None
    second = bench.preview()
    assert bench.region is not None
    np.testing.assert_array_equal(bench.region.polygon_px,
                                  TableRegion.rectangle(10, 10, 150, 110, (160, 120)).polygon_px)
    assert second.frame.shape == (120, 160, 3)
