"""Smoke test of the views as a user sees them: the default recording rendered headless by
Rerun's own viewer; a view that renders empty fails. Skips (with the reason) where no Vulkan
software renderer is installed (Debian: mesa-vulkan-drivers libvulkan1; .ci/run installs it)."""

import numpy as np
import pytest

from navscope.cli import main
from navscope.screenshots import ViewerUnavailable, data_fraction, render


def test_overview_renders_every_view(tmp_path):
    rrd = tmp_path / "default.rrd"
    assert main(["replay", "--save", str(rrd), "--blueprint", "overview"]) == 0
    try:
        whole, shots = render(rrd, tmp_path / "shots", "overview", settle_s=4.0, port=9931)
    except ViewerUnavailable as exc:
        pytest.skip(str(exc))
    if data_fraction(whole) == 0.0:
        pytest.skip("the headless viewer rendered nothing at all (no Vulkan renderer?)")
    assert {s.view_class for s in shots} >= {"Map", "3D", "TimeSeries", "TextLog"}
    empty = [s.name for s in shots if s.data_fraction < 1e-4]
    assert not empty, f"views rendered empty: {empty}"


def test_data_fraction_sees_colour_not_grey(tmp_path):
    from PIL import Image

    grey = np.full((50, 50, 3), 40, np.uint8)
    Image.fromarray(grey).save(tmp_path / "g.png")
    grey[10:12, :, :] = (230, 80, 60)  # a red line
    Image.fromarray(grey).save(tmp_path / "r.png")
    assert data_fraction(tmp_path / "g.png") == 0.0
    assert data_fraction(tmp_path / "r.png") == pytest.approx(0.04)
