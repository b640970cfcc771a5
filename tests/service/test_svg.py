"""The report's inline SVG charts: round ticks, and polylines broken where a source has no data."""

from __future__ import annotations

import numpy as np
import pytest

from mavcal.service import svg


@pytest.mark.parametrize(
    "lo, hi, n, ticks",
    [
        (0.0, 1.0, 4, [0.0, 0.5, 1.0]),  # step: the smallest 1, 2 or 5 x 10^k at least (hi - lo) / n
        (0.0, 1.0, 5, [0.0, 0.2, 0.4, 0.6, 0.8, 1.0]),
        (-31.0, 2.0, 4, [-30.0, -20.0, -10.0, 0.0]),
        (0.13, 0.47, 3, [0.2, 0.4]),
        (5.0, 5.0, 4, [5.0]),
    ],
)
def test_nice_ticks(lo, hi, n, ticks):
    assert svg.nice_ticks(lo, hi, n) == pytest.approx(ticks)


def test_a_line_with_gaps_is_drawn_in_pieces_and_bars_skip_missing_values():
    t = np.arange(6.0)
    y = np.array([0.0, 1.0, np.nan, np.nan, 2.0, 3.0])
    page = svg.panels([[svg.Panel("roll (deg)", [svg.Line(t, y, "#000")], xlabel="s")]], [("ref", "#000", "")])
    assert page.count("<polyline") == 2 and "roll (deg)" in page
    chart = svg.bars(["roll +15", "roll +30"], [("before", "#d00", [2.0, None]), ("after", "#00d", [0.1, 0.2])])
    assert chart.count("<rect") == 2 + 3  # two legend swatches, three bars (the missing one is left out)
