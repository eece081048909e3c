"""Camera sources, table region, HSV calibration and coverage measurement."""
