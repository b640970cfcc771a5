"""report.html: one self-contained page (no network: figures are PNG data URIs, the style is inline) from a
session bundle, readable on a laptop and printable.

The first screen says what happened: the verdict in words (mavcal.service.verdict), the per-sensor table
(fit with 1-sigma, what the autopilot now holds, what remains) and the attitude error per maneuver before
and after. Then the paper's Fig. 3 per maneuver, the fit residuals, the compass against its sphere, the noise
(only from a long still hold), the parameters applied and the rig's own errors.

Reads calibration.json, verification.json, plot_data.npz and the parameter backup, so `mavcal report SESSION`
can rebuild it. plot_data.npz keys (written by mavcal.service.plots): ``resid_<sensor>`` and
``resid_used_<sensor>`` (poses,); ``mag_raw_<inst>`` / ``mag_cal_<inst>`` (N, 3) field samples;
``allan_tau_<sensor>`` (M,), ``allan_adev_<sensor>`` (M, 3), ``allan_hold_s_<sensor>`` (); ``man_<k>_t`` (N,),
``man_<k>_ref`` and ``man_<k>_<source>`` (N, 3) attitude in deg for the sources of plots.MANEUVER_SOURCES.
"""

from __future__ import annotations

import base64
import html
import io
import re
from pathlib import Path

import numpy as np

from mavcal.errors import InputError, MavcalError
from mavcal.service import svg
from mavcal.service.bundle import read_table
from mavcal.service.plots import ALLAN_MIN_HOLD_S, MANEUVER_SOURCES
from mavcal.service.records import CalibrationRecord
from mavcal.service.verdict import FAILED, KEPT, MISMATCH, NOT_UPLOADED, WORSE, verdict_lines
from mavcal.tomlfile import Table

AXES = ("roll", "pitch", "yaw")
PARAM_ROWS = 20  #: rows per column of the parameter table
UNITS = {"acc": "m/s²", "gyro": "rad/s", "mag": "gauss"}
#: how each attitude source is drawn and named
STYLE = {
    "reference": ("#000000", "", "encoders (reference)"),
    "autopilot_before": ("#d62728", "5 3", "autopilot before"),
    "autopilot_after": ("#1f77b4", "", "autopilot after"),
    "ekf_full_fit": ("#2ca02c", "2 2", "mavcal full fit"),
}
HEADLINES = {
    KEPT: "Calibrated: the new parameters are on the vehicle and verified.",
    NOT_UPLOADED: "Calibrated, not uploaded: the vehicle is unchanged.",
    FAILED: "The calibration failed its check.",
    MISMATCH: "Mapping mismatch: the firmware did not do with the parameters what mavcal's model of it says.",
    WORSE: "Worse than before: the autopilot's attitude got worse with the new parameters.",
}
CSS = """
body{font:14px/1.45 system-ui,sans-serif;color:#222;max-width:1200px;margin:1.5em auto;padding:0 1em}
h1{font-size:1.5em;margin:0}h2{font-size:1.2em;border-bottom:1px solid #ccc;margin-top:1.6em}
.meta{color:#555;margin:.2em 0 1em}
.verdict{padding:.6em 1em;border-radius:6px;border-left:8px solid}
.verdict.pass{background:#eef8ee;border-color:#2e7d32}.verdict.fail{background:#fdeeee;border-color:#c62828}
.verdict h2{border:0;margin:.2em 0;font-size:1.3em}.verdict p{margin:.25em 0}
table{border-collapse:collapse;margin:.5em 0;font-size:12.5px}
td,th{border:1px solid #ccc;padding:3px 7px;vertical-align:top;text-align:left}th{background:#f3f3f3}
td.num{text-align:right;font-variant-numeric:tabular-nums}
pre.m{margin:0;font:11px/1.3 ui-monospace,monospace}
.first{display:grid;grid-template-columns:minmax(0,5fr) minmax(0,6fr);gap:16px;align-items:start}
table.sensors td:last-child{min-width:16em}.verdict ul{margin:.2em 0 .2em 1.2em;padding:0}
.params{display:flex;flex-wrap:wrap;gap:12px;align-items:flex-start}
.grid{display:grid;grid-template-columns:repeat(auto-fill,minmax(520px,1fr));gap:10px}
figure{margin:0 0 10px}figure img,figure svg{max-width:100%;height:auto}figcaption{font-size:12px;color:#555}
.note{color:#555}.warn{color:#8a4b00}
@media print{body{max-width:none;margin:0;font-size:11px}.first{display:block}
.grid{grid-template-columns:1fr 1fr}
figure,table,.verdict{break-inside:avoid}h2{break-after:avoid}}
"""


def _png(fig) -> str:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=80, bbox_inches="tight")
    plt.close(fig)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def _figure(uri: str, caption: str, kind: str) -> str:
    text = html.escape(caption)
    return f'<figure class="{kind}"><img src="{uri}" alt="{text}"><figcaption>{text}</figcaption></figure>'


def _table(rows: list[list[str]], header: list[str], cls: str = "", raw: bool = False) -> str:
    """A table; cells are escaped unless ``raw`` (cells the report built itself)."""
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    cell = (lambda c: c) if raw else html.escape
    body = "".join("<tr>" + "".join(f"<td>{cell(c)}</td>" for c in r) + "</tr>" for r in rows)
    return f'<table class="{cls}"><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>'


# -- first screen --------------------------------------------------------------------------------------


def _verdict_html(verification: dict, outcome: dict) -> str:
    """The verdict in words: a headline, then its three parts (service.verdict), or how the run ended."""
    verdict = verification.get("verdict")
    if isinstance(verdict, dict):
        try:
            lines = verdict_lines(verdict)
            passed = bool(verdict["passed"])
            headline = HEADLINES.get(verdict["outcome"], str(verdict["outcome"]))
            if not passed and verdict.get("uploaded"):
                headline += " The vehicle's parameters were put back from the backup."
            body = "".join(_verdict_line(line) for line in lines)
            return f'<div class="verdict {"pass" if passed else "fail"}"><h2>{html.escape(headline)}</h2>{body}</div>'
        except (KeyError, TypeError, ValueError):
            pass  # a verdict this mavcal cannot read: say how the run ended instead
    error = str(outcome.get("error") or "no verdict")
    phase = outcome.get("phase")
    ended = f"The run ended{f' in {phase}' if phase else ''} without a verdict."
    return f'<div class="verdict fail"><h2>{html.escape(ended)}</h2><p>{html.escape(error)}</p></div>'


def _verdict_line(line: str) -> str:
    """One part of the verdict; its indented continuation lines (what remains, per sensor) as a list."""
    first, *rest = line.split("\n")
    items = "".join(f"<li>{html.escape(r.strip())}</li>" for r in rest)
    return f"<p>{html.escape(first)}</p>" + (f"<ul>{items}</ul>" if items else "")


def _matrix(values, sigmas=None, digits: int = 5) -> str:
    """A vector or 3x3 matrix as aligned text, each value with its 1-sigma."""
    v = np.atleast_2d(np.asarray(values, float))
    s = None if sigmas is None else np.atleast_2d(np.asarray(sigmas, float))
    rows = []
    for i, row in enumerate(v):
        cells = [
            f"{x:+.{digits}f}" + (f" ±{s[i][j]:.1e}" if s is not None and np.isfinite(s[i][j]) else "")
            for j, x in enumerate(row)
        ]
        rows.append("  ".join(cells))
    return f'<pre class="m">{html.escape(chr(10).join(rows))}</pre>'


def _held(session: Path, manifest: dict, calibration: CalibrationRecord, verdict: dict) -> tuple[dict, str] | None:
    """The parameters the autopilot holds after the run and what they are (None without a backup): the
    projection over the backup when the upload was kept, else the backup (nothing uploaded, or put back)."""
    from mavcal.params import files

    name = Path(str(manifest.get("backup", ""))).name
    if not name or not (session / "params" / name).is_file():
        return None
    try:
        backup = files.read(session / "params" / name).values
    except MavcalError:
        return None
    values = _numbers((calibration.projection or {}).get("values"))
    if values and verdict.get("uploaded") and verdict.get("passed"):
        return {**backup, **values}, "after the upload"
    return backup, "unchanged (its own calibration)"


def _sensor_rows(session: Path, manifest: dict, calibration: CalibrationRecord, verdict: dict) -> list:
    from mavcal.params.autopilot import autopilot

    held = _held(session, manifest, calibration, verdict)
    remains = _strings(verdict.get("remains"))
    losses = {
        (loss.get("sensor"), loss.get("instance")): loss
        for loss in _list((calibration.projection or {}).get("losses"))
        if isinstance(loss, dict) and isinstance(loss.get("message"), str)
    }
    rows = []
    for name, s in calibration.sensors.items():
        sensor, inst = _sensor_key(name)
        unit = UNITS.get(sensor, "SI")
        holds = "not known (no parameter backup)"
        if held is not None and calibration.autopilot:
            try:
                ap = autopilot(calibration.autopilot)
                chain = ap.chain(held[0], sensor, ap.storage_instance(held[0], sensor, inst))
                holds = f"{held[1]}:<br>K {_matrix(chain.A, digits=4)}b {_matrix(chain.c, digits=4)}"
            except (MavcalError, KeyError, TypeError, ValueError):
                holds = "not readable from the backup"
        loss = losses.get((sensor, inst))
        if loss is None or loss.get("exact"):
            left = "nothing: the autopilot holds the whole fit"
        elif loss["message"] in remains:
            left = html.escape(loss["message"])
        else:
            left = html.escape(loss["message"]) + '<br><span class="note">(within 3 sigma of the fit: noise)</span>'
        rms = _numbers(s.details).get("residual_rms")
        rows.append(
            [
                f"<b>{html.escape(name)}</b><br>{html.escape(str(s.source or ''))}",
                _matrix(s.K, s.sigma_K, 4),
                _matrix(np.reshape(s.b, (3, 1)), np.reshape(s.sigma_b or [np.nan] * 3, (3, 1)), 4) + html.escape(unit),
                "n/a" if rms is None else f"{rms:.3g} {html.escape(unit)}",
                holds,
                left,
            ]
        )
    return rows


def _overview_chart(maneuvers: list[dict], marker: float | None) -> str:
    """Attitude error (deg RMS) per maneuver: the autopilot before and after, and mavcal's full fit; ``marker``:
    the RMS threshold."""
    groups = [(STYLE[label][2], STYLE[label][0], [_rms(m.get(label)) for m in maneuvers]) for label in MANEUVER_SOURCES]
    unit = "attitude error against the encoders, deg RMS (log scale)" + (
        f"; dashed: the threshold {marker:g} deg" if marker else ""
    )
    return svg.bars([m.get("name", "?") for m in maneuvers], groups, marker=marker, unit=unit)


def _sensor_key(name: str) -> tuple[str, int | None]:
    """calibration.json's sensor name ("acc0", "mag1") as (sensor, instance)."""
    match = re.fullmatch(r"([a-z]+)(\d+)", name)
    return (match[1], int(match[2])) if match else (name, None)


def _list(value) -> list:
    return value if isinstance(value, list) else []


def _strings(value) -> list[str]:
    """A list of sentences from the bundle, anything else in it left out (a damaged file is no crash)."""
    return [v for v in _list(value) if isinstance(v, str)]


def _threshold(verdict: dict) -> float | None:
    """The verdict's RMS threshold (deg), None when it has none this mavcal can read."""
    limits = _list(verdict.get("thresholds_deg"))
    return float(limits[0]) if limits and isinstance(limits[0], int | float) and np.isfinite(limits[0]) else None


def _rms(entry) -> float:
    value = entry.get("rms_deg") if isinstance(entry, dict) else None
    return np.nan if value is None else float(value)


# -- the detail ----------------------------------------------------------------------------------------


def _maneuver_plots(data: dict[str, np.ndarray], names: list[str]) -> list[str]:
    """Paper Fig. 3 per maneuver: the angles against the encoders (left) and each source's error (right)."""
    legend = [(text, color, dash) for color, dash, text in (STYLE[k] for k in ("reference", *MANEUVER_SOURCES))]
    out = []
    k = 0
    while f"man_{k}_t" in data:
        t, ref = data[f"man_{k}_t"], data[f"man_{k}_ref"]
        grid = []
        for axis in range(3):
            angles = svg.Panel(f"{AXES[axis]} (deg)", [svg.Line(t, ref[:, axis], "#000")])
            errors = svg.Panel(f"{AXES[axis]} error (deg)")
            for label in MANEUVER_SOURCES:
                est = data.get(f"man_{k}_{label}")
                if est is None:
                    continue
                color, dash, _ = STYLE[label]
                angles.lines.append(svg.Line(t, est[:, axis], color, dash))
                errors.lines.append(svg.Line(t, est[:, axis] - ref[:, axis], color, dash))
            grid.append([angles, errors])
        for p in grid[-1]:
            p.xlabel = "s from the maneuver's start"
        name = names[k] if k < len(names) else f"maneuver {k + 1}"
        chart = svg.panels(grid, legend, cls="maneuver-chart")
        caption = html.escape(f"{name}: attitude and its error against the encoders (paper Fig. 3)")
        out.append(f'<figure class="maneuver">{chart}<figcaption>{caption}</figcaption></figure>')
        k += 1
    return out


def _residual_plot(data: dict[str, np.ndarray], calibration: CalibrationRecord) -> str | None:
    """One row per sensor: the per-pose residuals whose RMS calibration.json gives as residual_rms."""
    import matplotlib.pyplot as plt

    names = [n for n in calibration.sensors if f"resid_{n}" in data]
    if not names:
        return None
    fig, axes = plt.subplots(len(names), 1, figsize=(9, 1.35 * len(names) + 0.4), squeeze=False)
    for ax, name in zip(axes[:, 0], names, strict=True):
        r = data[f"resid_{name}"]
        used = data.get(f"resid_used_{name}", np.ones(len(r))) > 0
        s = calibration.sensors[name]
        unit = UNITS.get(_sensor_key(name)[0], "SI")
        ax.bar(np.flatnonzero(used), r[used], color="#1f77b4", width=0.8)
        ax.bar(np.flatnonzero(~used), r[~used], color="#bbbbbb", width=0.8, label="rejected")
        ax.axhline(0, color="k", lw=0.6)
        rms = float(np.sqrt(np.mean(r[used] ** 2))) if used.any() else np.nan
        stated = _numbers(s.details).get("residual_rms")
        stated_text = "" if stated is None else f", calibration.json residual_rms {stated:.3g}"
        ax.set_title(f"{name} ({s.details.get('method', '?')}): RMS {rms:.3g} {unit}{stated_text}", fontsize=8.5)
        ax.tick_params(labelsize=7)
        ax.set_ylabel(unit, fontsize=8)
        if not used.all():
            ax.legend(fontsize=7)
    axes[-1, 0].set_xlabel("pose (then rotation, for a gyroscope) in the order of the plan", fontsize=8)
    fig.tight_layout()
    return _png(fig)


def _mag_plots(data: dict[str, np.ndarray], calibration: CalibrationRecord) -> list[str]:
    """Per compass: its samples before and after the fit in three projections against the fitted sphere's
    outline, and how far each calibrated sample sits from the sphere."""
    import matplotlib.pyplot as plt

    out = []
    for key in sorted(k for k in data if k.startswith("mag_raw_")):
        inst = key[len("mag_raw_") :]
        raw, cal = data[key], data.get(f"mag_cal_{inst}")
        fit = calibration.sensors.get(f"mag{inst}")
        if cal is None or fit is None:
            continue
        radius = float(fit.details.get("intensity_gauss") or np.median(np.linalg.norm(cal, axis=1)))
        fig, axes = plt.subplots(1, 4, figsize=(12, 3.1))
        ang = np.linspace(0, 2 * np.pi, 200)
        for ax, (i, j) in zip(axes[:3], [(0, 1), (0, 2), (1, 2)], strict=True):
            ax.plot(raw[:, i], raw[:, j], ".", ms=1.5, color="#bbbbbb", label="as sent (raw)")
            ax.plot(cal[:, i], cal[:, j], ".", ms=1.5, color="#1f77b4", label="calibrated")
            ax.plot(radius * np.cos(ang), radius * np.sin(ang), "k-", lw=0.8, label=f"sphere {radius:.4g} G")
            ax.set_aspect("equal")
            ax.set_xlabel(f"{'xyz'[i]} (gauss)", fontsize=8)
            ax.set_ylabel(f"{'xyz'[j]} (gauss)", fontsize=8)
            ax.tick_params(labelsize=7)
        axes[0].legend(fontsize=6.5, loc="lower left")
        off = (np.linalg.norm(cal, axis=1) - radius) * 1e3
        axes[3].hist(off, bins=40, color="#1f77b4")
        axes[3].set_xlabel("|m| - sphere radius (mgauss)", fontsize=8)
        axes[3].tick_params(labelsize=7)
        fig.tight_layout()
        out.append(_figure(_png(fig), f"compass {inst}: every sample against the fitted sphere", "compass"))
    return out


def _allan_plots(data: dict[str, np.ndarray], calibration: CalibrationRecord) -> list[str]:
    """Allan deviation where a long still hold was recorded, with the noise density (at tau = 1 s) and the
    bias instability (the floor / 0.664) read off it (curves of a bundle from before the hold was recorded with
    them are left out: they came from 1 s poses)."""
    import matplotlib.pyplot as plt

    out = []
    for key in sorted(k for k in data if k.startswith("allan_tau_")):
        sensor = key[len("allan_tau_") :]
        hold = float(data.get(f"allan_hold_s_{sensor}", 0.0))
        if hold < ALLAN_MIN_HOLD_S:
            continue
        tau, adev = data[key], data[f"allan_adev_{sensor}"]
        report = calibration.noise.get(sensor.rstrip("0123456789")) if isinstance(calibration.noise, dict) else None
        report = report if isinstance(report, dict) else {}
        unit = UNITS.get(sensor.rstrip("0123456789"), "SI")
        fig, ax = plt.subplots(figsize=(5.2, 3.4))
        for axis in range(3):
            ax.loglog(tau, adev[:, axis], marker=".", label="xyz"[axis])
        floors = np.argmin(adev, axis=0)
        ax.plot(tau[floors], adev[floors, range(3)], "kv", ms=5)
        ax.axvline(1.0, color="k", lw=0.6, ls="--")
        ax.set_xlabel("tau (s)", fontsize=8)
        ax.set_ylabel(f"Allan deviation ({unit})", fontsize=8)
        ax.legend(fontsize=7)
        ax.grid(True, which="both", alpha=0.3)
        ax.tick_params(labelsize=7)
        density = ", ".join(f"{v:.2e}" for v in _list(report.get("noise_density")) if isinstance(v, int | float))
        instability = ", ".join(
            f"{v:.2e}" + (" (still falling: at most)" if f == len(tau) - 1 else "")
            for v, f in zip(_list(report.get("bias_instability")), floors, strict=False)
            if isinstance(v, int | float)
        )
        caption = (
            f"{sensor}: Allan deviation over a {hold:.0f} s still hold; noise density (x, y, z) {density} "
            f"{unit}/√Hz, bias instability {instability} {unit} (the floors, ▼)"
        )
        out.append(_figure(_png(fig), caption, "allan"))
    return out


def _param_rows(calibration: CalibrationRecord) -> tuple[list[list[str]], str]:
    """The parameters written (name, before, after) and a sentence of what happened to them."""
    upload = calibration.upload if isinstance(calibration.upload, dict) else {}
    changed = upload.get("changed") if isinstance(upload.get("changed"), dict) else {}
    rows = [
        [str(n), f"{pair[0]:.7g}", f"{pair[1]:.7g}"]
        for n, pair in changed.items()
        if isinstance(pair, list) and len(pair) == 2 and all(isinstance(v, int | float) for v in pair)
    ]
    if not rows:
        values = _numbers((calibration.projection or {}).get("values"))
        rows = [[n, "", f"{v:.7g}"] for n, v in values.items()]
        return rows, "Nothing was uploaded; the values the projection found:" if rows else "No parameters."
    note = "Uploaded" + (", then rebooted" if upload.get("rebooted") else "")
    if (calibration.outcome or {}).get("exit_code") != 0:
        note += "; the run failed, so the backup was put back"
    return rows, note + "."


def _numbers(value) -> dict[str, float]:
    """A parameter name -> value table from the bundle, entries that are not numbers left out."""
    if not isinstance(value, dict):
        return {}
    return {str(k): float(v) for k, v in value.items() if isinstance(v, int | float) and not isinstance(v, bool)}


def _rig_rows(rig: dict) -> list[list[str]]:
    est, sig = _numbers(rig.get("estimated_deg")), _numbers(rig.get("sigma_deg"))
    return [[n.replace("_", " "), f"{value:+.3f}", f"{sig.get(n, float('nan')):.3f}"] for n, value in est.items()]


def _maneuvers(path: Path) -> list[dict]:
    """verification.json's maneuver rows, each source's statistics checked as numbers."""
    if not path.exists():
        return []
    rows = []
    for m in read_table(path).array("maneuvers", required=False):
        row = {"name": m.get("name", str)}
        for label in m.data:
            if isinstance(m.data[label], dict):
                e = m.table(label)
                row[label] = {key: _number(e, key) for key in ("rms_deg", "max_deg")}
        rows.append(row)
    return rows


def _number(table: Table, key: str) -> float | None:
    """A statistic; None where the writer stored NaN as null."""
    return None if table.data.get(key, 0) is None else table.get(key, float)


def _plot_data(path: Path) -> dict[str, np.ndarray]:
    """plot_data.npz's numeric arrays (none when the file is absent; a damaged one is named)."""
    if not path.exists():
        return {}
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: np.asarray(z[k], float) for k in z.files}
    except Exception as exc:  # noqa: BLE001 - a damaged zip fails in many ways (zipfile, zlib, numpy, OSError)
        raise InputError(f"{path}: not a readable plot data file ({type(exc).__name__})") from exc


def build_report(session: Path) -> Path:
    """Write session/report.html from the bundle and return its path."""
    import matplotlib

    matplotlib.use("Agg")
    manifest = read_table(session / "manifest.json").data
    calibration = CalibrationRecord.read(session / "calibration.json")
    verification_path = session / "verification.json"
    verification = read_table(verification_path).data if verification_path.exists() else {}
    maneuvers = _maneuvers(verification_path)
    data = _plot_data(session / "plot_data.npz")
    verdict = verification.get("verdict") if isinstance(verification.get("verdict"), dict) else {}
    ident = manifest.get("identity") if isinstance(manifest.get("identity"), dict) else {}
    e = html.escape
    parts = [
        f'<h1>mavcal calibration report</h1><p class="meta">{e(str(ident.get("autopilot", "?")))} '
        f"{e(str(ident.get('firmware_version', '?')))} · FC uid {e(str(ident.get('uid', '?')))} · "
        f"plan {e(str(manifest.get('plan', '?')))} · {e(str(manifest.get('created', '')))} · "
        f"mavcal {e(str(manifest.get('mavcal_version', '?')))}</p>",
    ]
    overview = ""
    if maneuvers:
        chart = _overview_chart(maneuvers, _threshold(verdict))
        overview = f'<figure class="overview"><h2>Attitude error per maneuver, before and after</h2>{chart}</figure>'
    parts += [
        f'<div class="first">{_verdict_html(verification, calibration.outcome or {})}{overview}</div>',
        "<h2>Sensors</h2>",
        _table(
            _sensor_rows(session, manifest, calibration, verdict),
            ["sensor", "fitted K (±1σ)", "fitted b (±1σ)", "residual RMS", "the autopilot holds", "what remains"],
            "sensors",
            raw=True,
        ),
    ]
    charts = _maneuver_plots(data, [m["name"] for m in maneuvers])
    if charts:
        parts += ['<h2>Each maneuver (paper Fig. 3)</h2><div class="grid">', *charts, "</div>"]
    residuals = _residual_plot(data, calibration)
    if residuals:
        parts += ["<h2>Fit residuals</h2>", _figure(residuals, "per pose, as the fits count them", "residuals")]
    compass = _mag_plots(data, calibration)
    if compass:
        parts += ["<h2>Compass against the fitted sphere</h2>", *compass]
    allan = _allan_plots(data, calibration)
    parts += ["<h2>Noise</h2>"]
    parts += (
        ['<div class="grid">', *allan, "</div>"]
        if allan
        else [
            '<p class="note">No long still hold was recorded, so no Allan deviation: the poses of this plan last '
            "about a second (tau up to 0.3 s, before any bias instability shows). The fast-hold plan opens with "
            "a 2 min hold.</p>"
        ]
    )
    rows, note = _param_rows(calibration)
    header = ["parameter", "before", "after"]
    columns = [_table(rows[k : k + PARAM_ROWS], header) for k in range(0, len(rows), PARAM_ROWS)]
    parts += [f"<h2>Parameters</h2><p>{e(note)}</p>", '<div class="params">', *columns, "</div>"]
    if isinstance(calibration.rig, dict) and calibration.rig:
        rig = calibration.rig
        chi2 = _numbers(rig).get("chi2_red", float("nan"))
        parts += [
            "<h2>The rig's own errors (estimated from the accelerometer's poses)</h2>",
            _table(_rig_rows(rig), ["error", "estimate (deg)", "1σ (deg)"], "rig"),
            f'<p class="note">{e(str(rig.get("model", "")))}. Not observable: {e(str(rig.get("unobservable", "")))}'
            f"; reduced chi-square {chi2:.2f} over {e(str(rig.get('n_poses', '?')))} "
            "poses.</p>",
        ]
    if calibration.warnings:
        items = (f'<li class="warn">{e(str(w))}</li>' for w in calibration.warnings)
        parts += ["<h2>Warnings</h2><ul>", *items, "</ul>"]
    title = f"mavcal report {e(str(ident.get('uid', '')))}"
    page = (
        f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>{title}</title>'
        f'<meta name="viewport" content="width=device-width, initial-scale=1"><style>{CSS}</style></head>'
        f"<body>\n{''.join(parts)}\n</body></html>\n"
    )
    path = session / "report.html"
    path.write_text(page)
    return path
