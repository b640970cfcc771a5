"""Failure kinds and their exit codes; the CLI prints the message and exits, never a traceback.

Exit codes (documented in README.md):
  0 success · 1 unexpected internal error · 2 usage/config/input error · 3 link (FC) error ·
  4 rig error · 5 fit quality · 6 verification failed · 7 parameter upload/validation ·
  8 mapping mismatch (the autopilot after the upload is not what its parameters should give) · 130 user abort
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator


class MavcalError(Exception):
    """A failure we can explain to the user. ``exit_code`` tells scripts which kind it was."""

    exit_code = 1


class InputError(MavcalError):
    """A malformed file, a bad option, a config value out of range."""

    exit_code = 2


class LinkError(MavcalError):
    """No heartbeat, a link that stopped answering, a parameter that never echoed."""

    exit_code = 3


class RebootRefused(LinkError):
    """The autopilot answered the reboot command with a refusal (PX4 SITL: DENIED)."""


class RigError(MavcalError):
    """Servo not found, wrong model or baud, hardware error, lost bus, a plan outside the limits."""

    exit_code = 4


class HardwareError(RigError):
    """A servo latched a hardware error (overload, overheating, ...): its torque is off; do not move it."""


class FitQualityError(MavcalError):
    """The data do not support a trustworthy fit (poorly observable, residuals too large)."""

    exit_code = 5


class VerificationError(MavcalError):
    """The attitude check after calibration did not pass."""

    exit_code = 6


class ParamError(MavcalError):
    """A parameter value refused by validation, or an upload that failed (and was restored)."""

    exit_code = 7


class MappingError(MavcalError):
    """The autopilot after the upload does not do what mavcal's model of its parameters predicts: the
    mapping is wrong for this firmware (restored; a retry on the same firmware fails the same way)."""

    exit_code = 8


class UserAbort(MavcalError):
    """Ctrl-C: the rig was stopped safely and the vehicle restored."""

    exit_code = 130


@contextlib.contextmanager
def ctrl_c_held() -> Iterator[None]:
    """Ignore Ctrl-C (SIGINT) while the block runs: what puts the rig or the vehicle back in a safe state (the
    torque off, the backup back) must not be cut off half done by a second Ctrl-C. The block is bounded by its own
    timeouts. Only the main thread has signals: elsewhere this does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def brief(value: object, limit: int = 60) -> str:
    """``repr(value)`` cut to ``limit`` characters: an error names the bad input without echoing all of it."""
    text = repr(value)
    if len(text) <= limit:
        return text
    size = len(value) if isinstance(value, str | bytes | list | dict) else len(text)
    return f"{text[:limit]}... ({size} long)"
