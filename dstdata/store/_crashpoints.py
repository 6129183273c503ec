"""Named crash points (failpoints) for the kill tests.

The writer calls :func:`crashpoint` between the steps of its sequence.  When the environment
variable ``DST_CRASHPOINT`` names that point, the process kills itself with ``SIGKILL`` there —
no cleanup, no ``finally``, no flush: exactly what a power cut or the OOM killer does.
``DST_CRASHPOINT=name@n`` fires on the ``n``-th time the point is reached (1-based; default 1),
so a test can kill inside, say, the third shard.  ``DST_CRASHPOINT=name@n:INT`` sends SIGINT to
the process's whole process group instead, as a terminal's Ctrl-C does (the process goes on
until its handler stops it: the Ctrl-C tests).  The variable is read once, at import; unset
(the normal case) a crash point costs one comparison.  Works from any thread: the signal goes
to the whole process.

Points (see ``docs/testing.md``): ``after-array:<array>`` (a shard's slice of one array is
written), ``before-fragment``/``after-fragment`` (a shard's table fragment, its commit marker),
``before-manifest``/``after-manifest`` (a domain's commit).
"""

from __future__ import annotations

import os
import signal
import threading

__all__ = ["crashpoint"]

_SPEC = os.environ.get("DST_CRASHPOINT", "")
_NAME, _, _REST = _SPEC.partition("@")
_NTH, _, _SIGNAL = _REST.partition(":")
_TARGET = int(_NTH) if _NTH else 1
_hits = 0
_lock = threading.Lock()


def crashpoint(name: str) -> None:
    """SIGKILL this process (or SIGINT its process group) if ``DST_CRASHPOINT`` selects
    ``name`` (and this is its n-th hit)."""
    global _hits
    if not _NAME or name != _NAME:
        return
    with _lock:
        _hits += 1
        fire = _hits == _TARGET
    if fire and _SIGNAL == "INT":
        os.killpg(os.getpgrp(), signal.SIGINT)
    elif fire:
        os.kill(os.getpid(), signal.SIGKILL)
