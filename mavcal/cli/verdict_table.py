"""The short table at the end of `mavcal calibrate`: the fitted sensors, the verify maneuvers, the verdict's
sentences (mavcal.service.verdict) and one status line."""

from __future__ import annotations

import numpy as np
from rich.console import Console
from rich.table import Table

from mavcal.service.verdict import verdict_lines


def _fmt(x, digits: int = 4) -> str:
    return "-" if x is None or (isinstance(x, float) and not np.isfinite(x)) else f"{x:.{digits}f}"


def print_verdict(result, console: Console | None = None) -> None:
    console = console or Console()
    sensors = result.calibration.sensors
    if sensors:
        projection = result.calibration.projection or {}
        losses = {f"{loss['sensor']}{loss['instance']}": loss for loss in projection.get("losses", [])}
        t = Table(title="Sensors: fitted (1-sigma), what the autopilot holds, what is lost")
        for col in ("sensor", "source", "max |K-I|", "|b|", "max 1-sigma b", "x CRB", "residual", "lost (deg)"):
            t.add_column(col)
        for name, s in sensors.items():
            k, b = np.array(s.K), np.array(s.b)
            loss = losses.get(name, {})
            t.add_row(
                name,
                s.source or "",
                _fmt(float(np.max(np.abs(k - np.eye(3))))),
                _fmt(float(np.linalg.norm(b))),
                _fmt(max(s.sigma_b or [float("nan")]), 6),
                _fmt(s.details.get("crb_ratio"), 2),
                _fmt(s.details.get("residual_rms"), 5),
                _fmt(loss.get("worst_deg"), 3),
            )
        console.print(t)
    rows = result.verification.get("maneuvers", [])
    if rows:
        t = Table(title="Verify maneuvers: attitude error RMS / max (deg) against the encoders")
        labels = ("autopilot_before", "autopilot_after", "ekf_predicted", "ekf_before", "ekf_after", "ekf_full_fit")
        t.add_column("maneuver")
        for label in labels:
            t.add_column(label.replace("_", " "))
        for row in rows:
            t.add_row(
                row["name"],
                *(
                    f"{_fmt(row[lb]['rms_deg'], 2)} / {_fmt(row[lb]['max_deg'], 2)}" if lb in row else "-"
                    for lb in labels
                ),
            )
        console.print(t)
    verdict = result.verification.get("verdict")
    if verdict:
        for part in verdict_lines(verdict):
            console.print(part, highlight=False)
    status = "[green]PASS[/green]" if result.ok else f"[red]FAIL[/red] (exit {result.exit_code}): {result.error}"
    console.print(f"mavcal: {status}; session bundle {result.bundle}")
