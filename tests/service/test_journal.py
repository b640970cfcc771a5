"""The upload journal: every state a killed session can leave is found by the next command on the bundle,
with the command that puts the vehicle back; settled states say nothing."""

from __future__ import annotations

import pytest

from mavcal.service import journal


@pytest.mark.parametrize(
    ("state", "words"),
    [
        (journal.CHANGING, "cut off while setting parameters"),
        (journal.CHANGED, "never judged"),
        (journal.RESTORE_FAILED, "restoring the backup failed"),
    ],
)
def test_an_unsettled_upload_says_how_to_restore(tmp_path, state, words):
    backup = tmp_path / "params" / "backup-1.params"
    j = journal.Journal(tmp_path, "udp:14550")
    j(journal.CHANGING, backup)
    j(state)
    message = journal.unfinished(tmp_path)
    assert words in message
    assert f"mavcal params restore {backup.resolve()} --fc udp:14550" in message


@pytest.mark.parametrize("state", [journal.KEPT, journal.RESTORED])
def test_a_settled_upload_or_none_says_nothing(tmp_path, state):
    assert journal.unfinished(tmp_path) is None  # nothing was ever changed
    j = journal.Journal(tmp_path, "udp:14550")
    j(journal.CHANGING, tmp_path / "params" / "backup-1.params")
    first = journal.read(tmp_path)["since"]
    j(state)
    assert journal.unfinished(tmp_path) is None
    assert journal.read(tmp_path)["since"] == first  # when the changes began, kept across the steps


def test_a_journal_that_cannot_be_read_is_not_taken_for_settled(tmp_path):
    (tmp_path / "params").mkdir()
    journal.path_of(tmp_path).write_bytes(b"\xff{not json")
    assert "cannot be read" in journal.unfinished(tmp_path)
