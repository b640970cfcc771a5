"""report.html of session bundles: build time, size, and what it holds (issue 15's limit: a demo's under 3 MB).

    python bench/report.py SESSION [SESSION ...]

Rebuilds each bundle's report (as `mavcal report SESSION` does) and prints the wall time, the page's size, the
share of it in PNG images and in inline SVG, and the number of maneuver charts and Allan plots.
"""

from __future__ import annotations

import argparse
import re
import time
from pathlib import Path

from mavcal.service.report import build_report


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sessions", nargs="+", type=Path)
    args = parser.parse_args()
    print(f"{'session':40s} {'build s':>8s} {'MB':>6s} {'PNG MB':>7s} {'SVG MB':>7s} {'maneuvers':>9s} {'allan':>5s}")
    for session in args.sessions:
        start = time.perf_counter()
        page = build_report(session).read_text()
        took = time.perf_counter() - start
        png = sum(len(m) for m in re.findall(r'src="data:image/png;base64,[^"]*"', page))
        svg = sum(len(m) for m in re.findall(r"<svg.*?</svg>", page, flags=re.S))
        charts = page.count('<figure class="maneuver">')
        allan = page.count('<figure class="allan">')
        size = len(page.encode()) / 1e6
        name = str(session)[-40:]
        print(f"{name:40s} {took:8.2f} {size:6.2f} {png / 1e6:7.2f} {svg / 1e6:7.2f} {charts:9d} {allan:5d}")


if __name__ == "__main__":
    main()
