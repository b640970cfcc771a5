"""report.html: one self-contained page (plots embedded as PNG data URIs) from a session bundle.

Reads calibration.json, verification.json and plot_data.npz, so `mavcal report SESSION` can rebuild it.
plot_data.npz keys: ``resid_<sensor>`` (poses, ) residual norms per pose; ``mag_raw_<inst>`` /
``mag_cal_<inst>`` (N, 3) field samples; ``allan_tau_<sensor>`` (M,) and ``allan_adev_<sensor>`` (M, 3);
``man_<k>_t`` (N,), ``man_<k>_ref`` / ``man_<k>_before`` / ``man_<k>_after`` (N, 3) attitude in deg.
"""

from __future__ import annotations

import base64
import html
import io
from pathlib import Path

import numpy as np

from mavcal.errors import InputError
from mavcal.service.bundle import read_table
from mavcal.service.records import CalibrationRecord
from mavcal.service.verdict import verdict_lines
from mavcal.tomlfile import Table


def _png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def _residual_plots(data: dict[str, np.ndarray]) -> list[tuple[str, str]]:
    import matplotlib.pyplot as plt

    out = []
    for key in sorted(k for k in data if k.startswith("resid_")):
        fig, ax = plt.subplots(figsize=(6, 2.6))
        r = data[key]
        ax.bar(np.arange(len(r)), r)
        ax.set_xlabel("pose")
        ax.set_ylabel("|residual| (SI)")
        ax.set_title(f"fit residual per pose: {key[6:]}")
        out.append((f"Residuals {key[6:]}", _png(fig)))
    return out


def _mag_plots(data: dict[str, np.ndarray]) -> list[tuple[str, str]]:
    import matplotlib.pyplot as plt

    out = []
    for key in sorted(k for k in data if k.startswith("mag_raw_")):
        inst = key[len("mag_raw_") :]
        raw, cal = data[key], data.get(f"mag_cal_{inst}")
        fig, axes = plt.subplots(1, 3, figsize=(10, 3.3))
        for ax, (i, j) in zip(axes, [(0, 1), (0, 2), (1, 2)], strict=True):
            ax.plot(raw[:, i], raw[:, j], ".", ms=2, label="before")
            if cal is not None:
                ax.plot(cal[:, i], cal[:, j], ".", ms=2, label="after")
                radius = float(np.median(np.linalg.norm(cal, axis=1)))
                ang = np.linspace(0, 2 * np.pi, 200)
                ax.plot(radius * np.cos(ang), radius * np.sin(ang), "k-", lw=0.8, label="sphere |m|")
            ax.set_aspect("equal")
            ax.set_xlabel("xyz"[i] + " (gauss)")
            ax.set_ylabel("xyz"[j] + " (gauss)")
        axes[0].legend(fontsize=7)
        fig.suptitle(f"compass {inst}: data before and after against the sphere")
        out.append((f"Magnetometer {inst}", _png(fig)))
    return out


def _allan_plots(data: dict[str, np.ndarray]) -> list[tuple[str, str]]:
    import matplotlib.pyplot as plt

    out = []
    for key in sorted(k for k in data if k.startswith("allan_tau_")):
        sensor = key[len("allan_tau_") :]
        tau, adev = data[key], data[f"allan_adev_{sensor}"]
        fig, ax = plt.subplots(figsize=(5, 3.3))
        for axis in range(3):
            ax.loglog(tau, adev[:, axis], label="xyz"[axis])
        ax.set_xlabel("tau (s)")
        ax.set_ylabel("Allan deviation (SI)")
        ax.set_title(f"Allan deviation: {sensor}")
        ax.legend()
        ax.grid(True, which="both", alpha=0.3)
        out.append((f"Allan {sensor}", _png(fig)))
    return out


def _maneuver_plots(data: dict[str, np.ndarray], names: list[str]) -> list[tuple[str, str]]:
    import matplotlib.pyplot as plt

    out = []
    k = 0
    while f"man_{k}_t" in data:
        t = data[f"man_{k}_t"]
        fig, axes = plt.subplots(3, 1, figsize=(7, 5), sharex=True)
        for axis, ax in enumerate(axes):
            ax.plot(t, data[f"man_{k}_ref"][:, axis], "k-", label="reference (encoders)")
            ax.plot(t, data[f"man_{k}_before"][:, axis], "r--", label="before")
            ax.plot(t, data[f"man_{k}_after"][:, axis], "b-", lw=0.9, label="after")
            ax.set_ylabel(["roll", "pitch", "yaw"][axis] + " (deg)")
        axes[0].legend(fontsize=7, ncol=3)
        axes[-1].set_xlabel("t (s)")
        name = names[k] if k < len(names) else f"maneuver {k}"
        fig.suptitle(f"{name}: attitude, reference vs before and after (paper Fig. 3)")
        out.append((name, _png(fig)))
        k += 1
    return out


def _table(rows: list[list[str]], header: list[str]) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


#: verification.json's attitude sources, in the report's order
SOURCES = ("autopilot_before", "autopilot_after", "ekf_predicted", "ekf_before", "ekf_after", "ekf_full_fit")


def _maneuvers(path: Path) -> list[tuple[str, list[tuple[str, str, str]]]]:
    """verification.json's maneuvers: per name the (source, RMS, max) rows, numbers checked."""
    if not path.exists():
        return []
    out = []
    for m in read_table(path).array("maneuvers", required=False):
        rows = []
        for label in SOURCES:
            if m.data.get(label):
                e = m.table(label)
                rows.append((label, *(_number(e, key) for key in ("rms_deg", "max_deg"))))
        out.append((m.get("name", str), rows))
    return out


def _verdict_html(path: Path, outcome: dict) -> str:
    """The verdict's three parts (service.verdict), or how the run ended when it has none."""
    verdict = read_table(path).data.get("verdict") if path.exists() else None
    if isinstance(verdict, dict):
        try:
            return "".join(f"<p>{html.escape(line)}</p>" for line in verdict_lines(verdict))
        except (KeyError, TypeError, ValueError):
            pass  # a verdict this mavcal cannot read: say how the run ended instead
    return f"<p>{html.escape(str(outcome.get('error') or 'no verdict'))}</p>"


def _number(table: Table, key: str) -> str:
    """A statistic as text; "n/a" where the writer stored NaN as null."""
    return "n/a" if table.data.get(key, 0) is None else f"{table.get(key, float):.3f}"


def _plot_data(path: Path) -> dict[str, np.ndarray]:
    """plot_data.npz's numeric arrays (none when the file is absent or damaged: the plots are a bonus)."""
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
    maneuvers = _maneuvers(session / "verification.json")
    data = _plot_data(session / "plot_data.npz")
    sensor_rows = []
    for name, s in calibration.sensors.items():
        sig = s.sigma_b or [float("nan")] * 3
        sensor_rows.append(
            [name, str(np.round(np.array(s.K), 5).tolist()), str(np.round(s.b, 5)), str(np.round(sig, 6))]
        )
    man_rows = [[name, label, rms, worst] for name, rows in maneuvers for label, rms, worst in rows]
    verdict_html = _verdict_html(session / "verification.json", calibration.outcome or {})
    sections = (
        _residual_plots(data)
        + _mag_plots(data)
        + _allan_plots(data)
        + _maneuver_plots(data, [name for name, _ in maneuvers])
    )
    figures = "".join(
        f'<figure><img src="{uri}" alt="{html.escape(title)}"><figcaption>{html.escape(title)}</figcaption></figure>'
        for title, uri in sections
    )
    ident = manifest.get("identity") if isinstance(manifest.get("identity"), dict) else {}
    page = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>mavcal report {html.escape(str(ident.get("uid", "")))}</title>
<style>body{{font-family:sans-serif;max-width:1100px;margin:2em auto}}table{{border-collapse:collapse}}
td,th{{border:1px solid #aaa;padding:2px 6px;font-size:12px}}figure{{display:inline-block;margin:8px}}</style>
</head><body>
<h1>mavcal calibration report</h1>
<p>FC {html.escape(str(ident.get("autopilot", "?")))} uid {html.escape(str(ident.get("uid", "?")))},
firmware {html.escape(str(ident.get("firmware_version", "?")))}, plan {html.escape(str(manifest.get("plan", "?")))},
mavcal {html.escape(str(manifest.get("mavcal_version", "?")))}.</p>
<h2>Verdict</h2>{verdict_html}
<h2>Sensors</h2>{_table(sensor_rows, ["sensor", "K", "b", "1-sigma b"])}
<h2>Verification</h2>{_table(man_rows, ["maneuver", "attitude from", "RMS (deg)", "max (deg)"])}
<h2>Plots</h2>{figures}
</body></html>
"""
    path = session / "report.html"
    path.write_text(page)
    return path
