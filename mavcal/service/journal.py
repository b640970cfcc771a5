"""The upload journal (a bundle's params/journal.json): where the session's changes to the vehicle stand.

It is written, fsynced, before the first parameter is set and after every step that changes what the vehicle
holds, so a session killed at any instant (SIGKILL, power) leaves a journal that says so; every later command
on the bundle (`fit`, `report`, `export`, `upload`, a fleet's resume) reads it and says how to put the vehicle
back. States: ``changing`` (parameters being set), ``changed`` (all set, the verdict still to come), ``kept``,
``restored``, ``restore failed``.
"""

from __future__ import annotations

import datetime as dt
import json
from pathlib import Path

from mavcal.service.bundle import write_json

CHANGING, CHANGED, KEPT, RESTORED, RESTORE_FAILED = "changing", "changed", "kept", "restored", "restore failed"
STATES = (CHANGING, CHANGED, KEPT, RESTORED, RESTORE_FAILED)


def path_of(bundle: Path) -> Path:
    return Path(bundle) / "params" / "journal.json"


class Journal:
    """The journal of one bundle; ``fc`` is how the vehicle was reached (for the restore command it prints)."""

    def __init__(self, bundle: Path, fc: str) -> None:
        self.bundle, self.fc = Path(bundle), fc
        self.backup: Path | None = None

    def __call__(self, state: str, backup: Path | None = None) -> None:
        """Record ``state`` (one of STATES); ``backup``: the parameter file that undoes the changes."""
        assert state in STATES, state
        self.backup = backup or self.backup
        since = read(self.bundle).get("since") if state != CHANGING else None
        now = dt.datetime.now(dt.UTC).isoformat()
        path = path_of(self.bundle)
        path.parent.mkdir(parents=True, exist_ok=True)
        backup_name = None if self.backup is None else str(Path(self.backup).resolve())
        write_json(path, {"state": state, "backup": backup_name, "fc": self.fc, "since": since or now, "updated": now},
                   fsync=True)  # fmt: skip


def read(bundle: Path) -> dict:
    """The journal's content, {} when the bundle has none (nothing was ever changed) or it cannot be read."""
    try:
        data = json.loads(path_of(bundle).read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) and data.get("state") in STATES else {}


def unfinished(bundle: Path) -> str | None:
    """What a later command must say of this bundle's vehicle, or None when its changes were settled."""
    journal = read(bundle)
    if not journal and path_of(bundle).exists():
        return (
            f"{bundle}: its upload journal {path_of(bundle)} cannot be read, so whether the vehicle holds part of an "
            f"upload is unknown. To be sure, put the backup back: mavcal params restore "
            f"{Path(bundle) / 'params'}/backup-*.params --fc ..."
        )
    state = journal.get("state")
    if state in (None, KEPT, RESTORED):
        return None
    held = {
        CHANGING: "was cut off while setting parameters: the vehicle may hold part of the new values",
        CHANGED: "finished but was never judged (the session ended before its verdict): the vehicle holds the "
        "new values unverified",
        RESTORE_FAILED: "was not undone: restoring the backup failed, the vehicle may hold part of the new values",
    }[state]
    fc = journal.get("fc") or "..."
    return (
        f"{bundle}: the upload of {journal.get('since', '?')} {held}. Put the backup back with: "
        f"mavcal params restore {journal.get('backup')} --fc {fc}"
    )
