"""The package graph of README's code map: each package imports only the ones below it."""

from __future__ import annotations

import re
from pathlib import Path

import mavcal

BASE = {"errors", "conventions", "samples", "tomlfile"}
ALLOWED = {
    "errors": set(),
    "conventions": set(),
    "samples": set(),
    "tomlfile": {"errors"},
    "calib": BASE,
    "params": BASE,
    "rig": BASE,
    "sim": BASE,
    "mavlink_bridge": BASE | {"params"},
    "service": BASE | {"calib", "params", "rig", "mavlink_bridge"},
    "fleet": BASE | {"calib", "params", "rig", "mavlink_bridge", "service"},
    "server": BASE | {"calib", "params", "rig", "mavlink_bridge", "service", "fleet"},
}
IMPORT = re.compile(r"^\s*(?:from|import) mavcal\.(\w+)", re.MULTILINE)


def test_every_package_imports_only_what_the_code_map_allows():
    root = Path(mavcal.__file__).parent
    found = []
    for path in root.rglob("*.py"):
        parts = path.relative_to(root).parts
        package = parts[0].removesuffix(".py")
        if package not in ALLOWED:
            continue  # cli, __init__, __main__: the top, may import anything
        for used in set(IMPORT.findall(path.read_text())) - {package}:
            if used not in ALLOWED[package]:
                found.append(f"{path.relative_to(root)} imports mavcal.{used}")
    assert not found, found
