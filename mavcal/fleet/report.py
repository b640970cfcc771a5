"""Fleet summaries from the store: one row per vehicle of a batch, as a rich table, CSV or an HTML page."""

from __future__ import annotations

import csv
import html
import math
from pathlib import Path
from typing import Any

import numpy as np

from mavcal.errors import InputError
from mavcal.fleet.store import Store
from mavcal.service.records import CalibrationRecord

COLUMNS = (
    "batch",
    "vehicle",
    "rig",
    "status",
    "uid",
    "session",
    "exit_code",
    "verification",
    "started_at",
    "finished_at",
    "sensors",
    "max_sigma_b",
    "error",
    "bundle",
)


def batch_rows(store: Store, batch: str) -> list[dict[str, Any]]:
    """Each vehicle of the batch with its latest session (in the order the batch first met them)."""
    rows = []
    for vehicle, entry in store.batch_entries(batch).items():
        session = store.session(entry["session_id"]) if entry["session_id"] else None
        row: dict[str, Any] = dict.fromkeys(COLUMNS)
        row.update(batch=batch, vehicle=vehicle, rig=entry["rig"], status=entry["status"])
        if session is not None:
            sensors = CalibrationRecord.from_dict(session["calibration"], f"session {session['id']}").sensors
            sigmas = [abs(float(s)) for fit in sensors.values() for s in (fit.sigma_b or []) if s is not None]
            row.update(
                uid=session["uid"],
                session=session["id"],
                exit_code=session["exit_code"],
                verification=session["verification_passed"],
                started_at=session["started_at"],
                finished_at=session["finished_at"],
                sensors=" ".join(sorted(sensors)),
                max_sigma_b=max(sigmas) if sigmas else None,
                error=session["error"],
                bundle=session["bundle"],
            )
        rows.append(row)
    return rows


def write_csv(rows: list[dict[str, Any]], path: Path) -> None:
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=COLUMNS)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: "" if row[k] is None else row[k] for k in COLUMNS})


def write_html(rows: list[dict[str, Any]], path: Path, title: str) -> None:
    """A self-contained page (no scripts, no external files) with one table and a status count."""
    counts: dict[str, int] = {}
    for row in rows:
        counts[row["status"]] = counts.get(row["status"], 0) + 1
    head = "".join(f"<th>{html.escape(c)}</th>" for c in COLUMNS)
    body = "\n".join(
        f'<tr class="{html.escape(str(row["status"]))}">'
        + "".join(f"<td>{html.escape(format_cell(row[c]))}</td>" for c in COLUMNS)
        + "</tr>"
        for row in rows
    )
    summary = ", ".join(f"{n} {html.escape(s)}" for s, n in sorted(counts.items())) or "no vehicles"
    path.write_text(
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        f"<title>{html.escape(title)}</title><style>"
        "body{font-family:sans-serif}table{border-collapse:collapse}"
        "td,th{border:1px solid #ccc;padding:2px 6px;font-size:90%}"
        "tr.done{background:#e8f6e8}tr.failed{background:#fbe4e4}"
        f"</style></head><body><h1>{html.escape(title)}</h1><p>{summary}</p>"
        f"<table><thead><tr>{head}</tr></thead><tbody>\n{body}\n</tbody></table></body></html>\n"
    )


def format_cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return "nan" if math.isnan(value) else f"{value:.3g}"
    return str(value)


#: units of each sensor's offsets b, for the drift chart
UNITS = {"acc": "m/s²", "gyro": "rad/s", "mag": "gauss"}


def drift_plot(history: list[dict[str, Any]], drift: list, path: Path, title: str) -> Path:
    """A PNG drift chart of one FC: per sensor, each offset b[i] minus its first good calibration's with ±1σ
    bars, session by session; the moves ``drift`` flags (store.DriftItem.exceeds) as large red dots."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    good = [s for s in history if s["ok"]]
    sensors = sorted({name for s in good for name in (s["calibration"] or {}).get("sensors", {})})
    if len(good) < 2 or not sensors:
        raise InputError(f"{title}: a drift chart needs two good calibrations, the store has {len(good)}")
    cols = min(3, len(sensors))
    rows = math.ceil(len(sensors) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 2.9 * rows), squeeze=False)
    flagged = {(d.sensor, d.element, d.to_session) for d in drift if d.exceeds}
    for ax, sensor in zip(axes.ravel(), sensors, strict=False):
        fits = [(s["id"], s["calibration"]["sensors"][sensor]) for s in good if sensor in s["calibration"]["sensors"]]
        ids = [sid for sid, _ in fits]
        first = fits[0][1]["b"]
        for i, color in enumerate(("tab:red", "tab:blue", "tab:green")):
            delta = [fit["b"][i] - first[i] for _, fit in fits]
            sigma = [(fit.get("sigma_b") or [0.0] * 3)[i] for _, fit in fits]
            x = np.arange(len(ids)) + (i - 1) * 0.04  # side by side: the three bars would hide one another
            ax.errorbar(x, delta, yerr=sigma, color=color, marker="o", ms=3, capsize=2, label="xyz"[i])
            moved = [k for k, sid in enumerate(ids) if (sensor, f"b[{i}]", sid) in flagged]
            ax.plot(x[moved], [delta[k] for k in moved], "o", ms=9, mfc="none", mec="#b00000", mew=2)
        ax.axhline(0, color="k", lw=0.6)
        ax.set_xticks(range(len(ids)), [f"#{sid}" for sid in ids], fontsize=8)
        ax.set_title(f"{sensor}: offsets b since session #{ids[0]}", fontsize=9)
        ax.set_ylabel(UNITS.get(sensor.rstrip("0123456789"), "SI"), fontsize=8)
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=7)
    for ax in axes.ravel()[len(sensors) :]:
        ax.set_visible(False)
    fig.suptitle(f"{title}: drift (±1σ; red circles: moves beyond the combined sigma bound)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, format="png", dpi=100)
    plt.close(fig)
    return path
