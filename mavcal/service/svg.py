"""Small inline-SVG charts for report.html: line panels and horizontal bars. Inline SVG stays sharp in
print, weighs a few kB and takes milliseconds, where matplotlib took seconds per figure for the eighteen
maneuvers of a run."""

from __future__ import annotations

import html
import math
from dataclasses import dataclass, field

import numpy as np

FONT = 'font-family="system-ui,sans-serif" font-size="10"'


@dataclass
class Line:
    x: np.ndarray
    y: np.ndarray
    color: str
    dash: str = ""  #: SVG stroke-dasharray, "" for solid


@dataclass
class Panel:
    ylabel: str
    lines: list[Line] = field(default_factory=list)
    xlabel: str = ""


def nice_ticks(lo: float, hi: float, n: int = 4) -> list[float]:
    """About ``n`` round tick values (1, 2 or 5 times a power of ten apart) covering [lo, hi]."""
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        return [lo] if math.isfinite(lo) else [0.0]
    raw = (hi - lo) / n
    power = 10 ** math.floor(math.log10(raw))
    step = next(m * power for m in (1, 2, 5, 10) if m * power >= raw)
    first = math.ceil(lo / step - 1e-9)
    return [k * step for k in range(first, int(math.floor(hi / step + 1e-9)) + 1)]


def _fmt(v: float) -> str:
    return f"{v:.4g}"


def _range(values: list[np.ndarray]) -> tuple[float, float]:
    finite = np.concatenate([v[np.isfinite(v)] for v in values] or [np.zeros(0)])
    if finite.size == 0:
        return 0.0, 1.0
    lo, hi = float(finite.min()), float(finite.max())
    pad = (hi - lo) * 0.05 or max(abs(hi), 1e-3) * 0.05
    return lo - pad, hi + pad


def _polyline(x: np.ndarray, y: np.ndarray, sx, sy, color: str, dash: str) -> str:
    """One polyline per run of finite points."""
    out = []
    ok = np.isfinite(x) & np.isfinite(y)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], ok.astype(int), [0]]))).reshape(-1, 2)
    for a, b in edges:
        pts = " ".join(f"{sx(xi):.1f},{sy(yi):.1f}" for xi, yi in zip(x[a:b], y[a:b], strict=True))
        dashes = f' stroke-dasharray="{dash}"' if dash else ""
        out.append(f'<polyline fill="none" stroke="{color}" stroke-width="1.2"{dashes} points="{pts}"/>')
    return "".join(out)


def panels(
    grid: list[list[Panel]], legend: list[tuple[str, str, str]], *, width: int = 560, row_h: int = 92, cls: str = ""
) -> str:
    """Rows of line panels sharing each column's x range; ``legend``: (label, color, dash) on top."""
    ncols = max(len(row) for row in grid)
    left, right, top, gap, bottom = 46, 8, 22, 18, 30
    pw = (width - ncols * (left + right)) / ncols
    ph = row_h - gap
    height = top + len(grid) * row_h + bottom - gap
    parts = [
        f'<svg class="{cls}" xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
        f'viewBox="0 0 {width} {height}" {FONT}>'
    ]
    x = 6
    for label, color, dash in legend:
        dashes = f' stroke-dasharray="{dash}"' if dash else ""
        parts.append(f'<line x1="{x}" y1="10" x2="{x + 18}" y2="10" stroke="{color}" stroke-width="2"{dashes}/>')
        parts.append(f'<text x="{x + 22}" y="13">{html.escape(label)}</text>')
        x += 30 + 6.2 * len(label)
    for c in range(ncols):
        column = [row[c] for row in grid if c < len(row)]
        x0, x1 = _range([ln.x for p in column for ln in p.lines])
        xticks = nice_ticks(x0, x1)
        for r, row in enumerate(grid):
            if c >= len(row):
                continue
            p = row[c]
            ox, oy = c * (left + right + pw) + left, top + r * row_h
            y0, y1 = _range([ln.y for ln in p.lines])

            def sx(v, ox=ox, x0=x0, x1=x1):
                return ox + (v - x0) / (x1 - x0) * pw

            def sy(v, oy=oy, y0=y0, y1=y1):
                return oy + ph - (v - y0) / (y1 - y0) * ph

            parts.append(f'<rect x="{ox}" y="{oy}" width="{pw:.1f}" height="{ph}" fill="none" stroke="#999"/>')
            for t in nice_ticks(y0, y1, 3):
                parts.append(f'<line x1="{ox}" x2="{ox + pw:.1f}" y1="{sy(t):.1f}" y2="{sy(t):.1f}" stroke="#eee"/>')
                parts.append(f'<text x="{ox - 3}" y="{sy(t) + 3:.1f}" text-anchor="end">{_fmt(t)}</text>')
            for t in xticks:
                parts.append(f'<line x1="{sx(t):.1f}" x2="{sx(t):.1f}" y1="{oy}" y2="{oy + ph}" stroke="#eee"/>')
            if r == len(column) - 1:
                for t in xticks:
                    parts.append(f'<text x="{sx(t):.1f}" y="{oy + ph + 11}" text-anchor="middle">{_fmt(t)}</text>')
                if p.xlabel:
                    label = html.escape(p.xlabel)
                    parts.append(f'<text x="{ox + pw / 2:.1f}" y="{oy + ph + 23}" text-anchor="middle">{label}</text>')
            parts.append(
                f'<text transform="translate({ox - 34},{oy + ph / 2:.1f}) rotate(-90)" text-anchor="middle">'
                f"{html.escape(p.ylabel)}</text>"
            )
            parts += [_polyline(ln.x, ln.y, sx, sy, ln.color, ln.dash) for ln in p.lines]
    parts.append("</svg>")
    return "".join(parts)


def bars(
    names: list[str], groups: list[tuple[str, str, list[float]]], *, marker: float | None = None, unit: str = ""
) -> str:
    """Horizontal grouped bars on a log axis, one row per name; ``groups``: (label, color, values);
    ``marker``: a vertical dashed line (a threshold)."""
    finite = [v for _, _, vs in groups for v in vs if v is not None and math.isfinite(v) and v > 0]
    lo = 10 ** math.floor(math.log10(min(finite + [marker or 1.0]))) if finite else 0.01
    hi = 10 ** math.ceil(math.log10(max(finite + [marker or 1.0]))) if finite else 10.0
    hi = max(hi, lo * 10)  # at least a decade, also when every value is one power of ten
    width, left, top, row = 640, 116, 24, 6 + 6 * len(groups)
    plot_w = width - left - 20
    height = top + row * len(names) + 34

    def sx(v: float) -> float:
        return left + (math.log10(v) - math.log10(lo)) / (math.log10(hi) - math.log10(lo)) * plot_w

    parts = [
        f'<svg class="bars" xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
        f'viewBox="0 0 {width} {height}" {FONT}>'
    ]
    x = left
    for label, color, _ in groups:
        parts.append(f'<rect x="{x}" y="5" width="12" height="9" fill="{color}"/>')
        parts.append(f'<text x="{x + 16}" y="13">{html.escape(label)}</text>')
        x += 30 + 6.2 * len(label)
    bottom = top + row * len(names)
    decade = lo
    while decade <= hi * 1.0001:
        parts.append(f'<line x1="{sx(decade):.1f}" x2="{sx(decade):.1f}" y1="{top}" y2="{bottom}" stroke="#ddd"/>')
        parts.append(f'<text x="{sx(decade):.1f}" y="{bottom + 12}" text-anchor="middle">{_fmt(decade)}</text>')
        decade *= 10
    parts.append(f'<text x="{left + plot_w / 2}" y="{bottom + 28}" text-anchor="middle">{html.escape(unit)}</text>')
    for i, name in enumerate(names):
        y = top + i * row
        parts.append(f'<text x="{left - 6}" y="{y + row / 2 + 3:.1f}" text-anchor="end">{html.escape(name)}</text>')
        for k, (label, color, values) in enumerate(groups):
            v = values[i]
            if v is None or not math.isfinite(v) or v <= 0:
                continue
            tip = f"{name}, {label}: {v:.3f}"
            parts.append(
                f'<rect x="{left}" y="{y + 3 + 6 * k}" width="{max(sx(max(v, lo)) - left, 1):.1f}" height="5" '
                f'fill="{color}"><title>{html.escape(tip)}</title></rect>'
            )
    if marker is not None:
        parts.append(
            f'<line x1="{sx(marker):.1f}" x2="{sx(marker):.1f}" y1="{top}" y2="{bottom}" stroke="#000" '
            'stroke-dasharray="4 3"/>'
        )
    parts.append("</svg>")
    return "".join(parts)
