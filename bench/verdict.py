"""The verdict's four cases on the virtual bench (tests/test_verdict_bench.py, datasheet-corner truths):
per bundle, the exit code and outcome, the settle waits (FC seconds waited / FC time since boot at the end),
the autopilot's own ATTITUDE before -> after (worst maneuver, deg RMS), how far the autopilot and what the FC
sends (mavcal's EKF) are above the prediction at most and where, the autopilot's tilt at level, the full-fit
EKF (RMS / max) and how many sentences of what remains.

Usage: python bench/verdict.py --run DIR       (runs the bench tests one at a time into DIR, then the table)
       python bench/verdict.py DIR...          (the table of bundles already made, e.g. a pytest --basetemp)
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TESTS = ROOT / "tests" / "test_verdict_bench.py"
NAN = float("nan")
CASES = ("good_and_holdable", "not_fully_holdable", "wrong_offset_sign", "worse_than_before")


def row(session: Path) -> list[str]:
    result = json.loads((session / "result.json").read_text())
    v = result.get("verification") or {}
    verdict, rows = v.get("verdict", {}), v.get("maneuvers", [])

    def above(source: str) -> str:
        paired = [r for r in rows if source in r and "ekf_predicted" in r]  # a split excursion has no pair
        ex = {r["name"]: r[source]["rms_deg"] - r["ekf_predicted"]["rms_deg"] for r in paired}
        worst = max(ex, key=ex.get, default=None)
        return "-" if worst is None else f"{ex[worst]:+.3f} ({worst})"

    def num(key: str, fmt: str = ".2f") -> str:
        return format(verdict.get(key, float("nan")), fmt)

    waits = " / ".join(f"{w['waited_s']:.1f}@{w.get('boot_s', NAN):.1f}" for w in v.get("convergence", {}).values())
    level = v.get("level", {}).get("autopilot_after", {}).get("tilt_deg", NAN)
    return [
        session.parent.name,
        str(result["exit_code"]),
        verdict.get("outcome", "-"),
        waits or "-",
        f"{num('autopilot_before_rms_deg')} -> {num('autopilot_after_rms_deg')}",
        above("autopilot_after"),
        above("ekf_after"),
        f"{level:.3f}",
        f"{num('calibration_rms_deg', '.3f')} / {num('calibration_max_deg', '.3f')}",
        str(len(verdict.get("remains", ()))),
    ]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dirs", nargs="*", type=Path)
    parser.add_argument("--run", type=Path, help="run the bench tests one at a time into this directory first")
    args = parser.parse_args()
    dirs = list(args.dirs)
    if args.run:
        for case in CASES:  # one at a time: a loaded 2-core machine starves the bench otherwise
            base = args.run / case
            cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(TESTS), "-k", case]
            subprocess.run([*cmd, "--basetemp", str(base)], cwd=ROOT, check=False)
            dirs.append(base)
    sessions = sorted(s for d in dirs for s in d.glob("**/session") if (s / "result.json").exists())
    head = ["case", "exit", "outcome", "waits FC s (@boot)", "AP before -> after", "AP - predicted",
            "FC data - predicted", "AP level tilt", "full fit RMS / max", "remains"]  # fmt: skip
    print(" | ".join(head))
    for s in sessions:
        if "current" not in s.parent.name:  # pytest's 'current' links repeat the numbered dirs
            print(" | ".join(row(s)))
    return 0 if sessions else 1


if __name__ == "__main__":
    sys.exit(main())
