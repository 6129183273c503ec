"""Concurrent writers: one lock around every manifest update, one lease per domain write.

**Manifest lock.**  ``dst.json`` is read, changed and rewritten on every commit; two commits
of different domains at the same instant would otherwise both read the old manifest and the
second rename would erase the first's domain.  :func:`store_lock` serialises that
read-modify-write: on a local path an exclusive ``fcntl.flock`` on ``STORE/.dst.lock`` (held
by the kernel, released when the process dies, so a killed committer never leaves it
stuck); on other fsspec filesystems a per-process lock, which is exact for ``memory://`` and
means *one committer process at a time* for object stores (see ``docs/store-format.md``,
"Concurrency and damage").

**Leases.**  A domain (or layer) write holds ``staging/<domain>/lease.json`` (layers:
``layer-staging/<domain>/<layer>/lease.json``) naming host, pid, the process's start time and
when the write began.  It is created by exclusive create (``os.link`` of a complete temporary
file locally, ``pipe_file(mode="create")`` — S3 ``If-None-Match: *`` — elsewhere), under the
manifest lock.  A second writer of the same domain gets :class:`LeaseHeldError` naming the
holder.  A lease whose pid is dead on this host (or belongs to a new process reusing the pid)
is *stale*: the next writer on this host takes it over automatically, which is how a rerun
after a kill resumes.  A lease held by this very process (an earlier attempt that raised) is
reused.  A lease from another host cannot be checked from here; break it with
``dstdata lease break STORE --domain D --force`` once that writer is known to be gone.
Commit removes the staging folder, lease included, after the manifest lists the domain.
"""

from __future__ import annotations

import json
import logging
import os
import socket
import threading
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from datetime import UTC, datetime
from typing import Any

from dstdata.errors import LeaseHeldError, UsageError
from dstdata.store._fs import StoreLocation

__all__ = [
    "LEASE",
    "LOCK_FILE",
    "Lease",
    "acquire_lease",
    "break_lease",
    "check_lease_ours",
    "check_staging_free",
    "clear_staging",
    "lease_parts",
    "lease_state",
    "list_leases",
    "read_lease",
    "release_lease",
    "store_lock",
]

log = logging.getLogger(__name__)

LOCK_FILE = ".dst.lock"
LEASE = "lease.json"

_local = threading.local()  # re-entrancy: roots whose lock this thread already holds
_process_locks: dict[str, threading.RLock] = {}
_process_locks_guard = threading.Lock()


@contextmanager
def store_lock(loc: StoreLocation) -> Iterator[None]:
    """Exclusive lock on the store at ``loc`` for the duration of the block (re-entrant
    within one thread).  Local paths: ``flock`` on ``.dst.lock``; other filesystems: a lock
    per process and URL (one committer process for object stores)."""
    held: set[str] = getattr(_local, "held", set())
    _local.held = held
    if loc.url in held:
        yield
        return
    if loc.is_local:
        os.makedirs(loc.root, exist_ok=True)
        fd = os.open(os.path.join(loc.root, LOCK_FILE), os.O_RDWR | os.O_CREAT, 0o644)
        try:
            import fcntl

            fcntl.flock(fd, fcntl.LOCK_EX)
            held.add(loc.url)
            try:
                yield
            finally:
                held.discard(loc.url)
                fcntl.flock(fd, fcntl.LOCK_UN)
        finally:
            os.close(fd)
    else:
        with _process_locks_guard:
            lock = _process_locks.setdefault(loc.url, threading.RLock())
        with lock:
            held.add(loc.url)
            try:
                yield
            finally:
                held.discard(loc.url)


# -- leases ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Lease:
    """Who writes a domain: ``host``, ``pid``, ``pid_start`` (the process's start time in
    clock ticks since boot from ``/proc``, to tell a reused pid; None elsewhere), ``started``
    (ISO 8601 UTC) and ``what`` (``domain 'kitti'``)."""

    host: str
    pid: int
    started: str
    what: str
    pid_start: str | None = None

    def describe(self) -> str:
        return f"host {self.host} pid {self.pid} since {self.started}"


def lease_parts(domain: str, layer: str | None = None) -> tuple[str, ...]:
    """Path parts, relative to the store, of the lease of a domain (or layer) write."""
    if layer is None:
        return ("staging", domain, LEASE)
    return ("layer-staging", domain, *layer.split("/"), LEASE)


def _pid_start(pid: int) -> str | None:
    try:
        with open(f"/proc/{pid}/stat") as f:
            stat = f.read()
    except OSError:
        return None
    fields = stat.rsplit(")", 1)[-1].split()
    return fields[19] if len(fields) > 19 else None  # field 22 of proc(5): starttime


def _pid_state(pid: int) -> str | None:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[-1].split()[0]
    except (OSError, IndexError):
        return None


def _alive(pid: int, pid_start: str | None) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # exists, owned by someone else
    if _pid_state(pid) in ("Z", "X"):  # killed, not yet reaped by its parent
        return False
    if pid_start is not None:
        now = _pid_start(pid)
        if now is not None and now != pid_start:
            return False  # the pid was reused by a later process
    return True


def _this_process(what: str) -> Lease:
    pid = os.getpid()
    return Lease(
        host=socket.gethostname(),
        pid=pid,
        started=datetime.now(UTC).isoformat(timespec="seconds"),
        what=what,
        pid_start=_pid_start(pid),
    )


def read_lease(loc: StoreLocation, parts: tuple[str, ...]) -> Lease | None:
    """The lease at ``parts``, None when there is none; an unreadable lease (a writer
    killed while creating it — cannot happen locally, where it appears whole) reads as a
    lease of pid -1 (stale)."""
    try:
        data: dict[str, Any] = json.loads(loc.read_bytes(*parts))
        return Lease(
            host=str(data["host"]),
            pid=int(data["pid"]),
            started=str(data["started"]),
            what=str(data.get("what", "")),
            pid_start=data.get("pid_start"),
        )
    except FileNotFoundError:
        return None
    except (ValueError, KeyError, TypeError):
        return Lease(socket.gethostname(), -1, "unknown (unreadable lease file)", "")


def lease_state(lease: Lease) -> str:
    """``mine`` (this process), ``alive`` (another live process on this host), ``stale``
    (its process is gone) or ``unknown`` (another host: cannot be checked from here)."""
    if lease.host != socket.gethostname():
        return "unknown"
    if lease.pid == os.getpid() and lease.pid_start == _pid_start(os.getpid()):
        return "mine"
    if lease.pid > 0 and _alive(lease.pid, lease.pid_start):
        return "alive"
    return "stale"


def _held_error(loc: StoreLocation, parts: tuple[str, ...], lease: Lease, what: str) -> str:
    path = f"{loc.url}/{'/'.join(parts)}"
    domain = parts[1]
    layer = "/".join(parts[2:-1]) if parts[0] == "layer-staging" else None
    cmd = f"dstdata lease break {loc.url} --domain {domain}" + (
        f" --layer {layer}" if layer else ""
    )
    if lease_state(lease) == "unknown":
        how = (
            f"it is on another host, so whether it still runs cannot be checked from here; "
            f"once it is known to be gone, break the lease with: {cmd} --force"
        )
    else:
        how = (
            "that process is still running; wait for it to finish (a lease of a dead process "
            f"on this host is taken over automatically, or broken with: {cmd})"
        )
    return (
        f"{loc.url}: {what} is being written by another writer: {lease.describe()} "
        f"(lease {path}); {how}"
    )


def _create_exclusive(loc: StoreLocation, parts: tuple[str, ...], data: bytes) -> bool:
    """Create the file ``parts`` holding ``data`` only if it does not exist; False if it
    does.  Local: a complete temporary file hard-linked into place (atomic, never partial)."""
    target = loc.path(*parts)
    parent = target.rsplit("/", 1)[0]
    loc.fs.makedirs(parent, exist_ok=True)
    if loc.is_local:
        tmp = f"{target}.{uuid.uuid4().hex}.partial"
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        try:
            os.link(tmp, target)
            return True
        except FileExistsError:
            return False
        finally:
            os.unlink(tmp)
    try:
        loc.fs.pipe_file(target, data, mode="create")  # S3: PUT with If-None-Match: *
        return True
    except FileExistsError:
        return False


def acquire_lease(loc: StoreLocation, parts: tuple[str, ...], *, what: str) -> Lease:
    """Take the lease at ``parts`` for this process, or raise :class:`LeaseHeldError`.

    A stale lease (dead pid on this host) is taken over with a warning; this process's own
    lease is returned as it is."""
    with store_lock(loc):
        current = read_lease(loc, parts)
        if current is not None:
            state = lease_state(current)
            if state == "mine":
                return current
            if state != "stale":
                raise LeaseHeldError(_held_error(loc, parts, current, what))
            log.warning(
                "%s: taking over the stale lease of %s (%s): that process is gone",
                loc.url,
                what,
                current.describe(),
            )
            loc.remove(*parts)
        lease = _this_process(what)
        data = json.dumps(asdict(lease), indent=2, sort_keys=True).encode()
        if not _create_exclusive(loc, parts, data):  # another writer on an unlocked backend
            other = read_lease(loc, parts) or lease
            raise LeaseHeldError(_held_error(loc, parts, other, what))
        return lease


def check_lease_ours(loc: StoreLocation, parts: tuple[str, ...], *, what: str) -> None:
    """Before committing: :class:`LeaseHeldError` when the lease was broken and taken by
    another writer meanwhile (that writer's shards would mix with ours).  No lease at all
    (a writer from before leases, or one broken and not retaken) is accepted."""
    current = read_lease(loc, parts)
    if current is not None and lease_state(current) not in ("mine", "stale"):
        raise LeaseHeldError(
            _held_error(loc, parts, current, what) + "; this writer's lease was broken, so "
            "it does not commit"
        )


def break_lease(
    loc: StoreLocation, parts: tuple[str, ...], *, what: str, force: bool = False
) -> Lease | None:
    """Remove the lease at ``parts`` and return it (None when there was none).

    A stale lease is removed; a lease of a live process on this host is refused
    (:class:`UsageError`: stop that process first); one from another host needs ``force``."""
    with store_lock(loc):
        current = read_lease(loc, parts)
        if current is None:
            return None
        state = lease_state(current)
        if state in ("alive", "mine") or (state == "unknown" and not force):
            hint = (
                "stop that process first"
                if state != "unknown"
                else "it is on another host; pass --force once it is known to be gone"
            )
            raise UsageError(
                f"{loc.url}: the lease on {what} is held by {current.describe()}, which "
                f"{'is still running' if state != 'unknown' else 'cannot be checked from here'}"
                f"; {hint}"
            )
        loc.remove(*parts)
        log.warning("%s: broke the lease on %s (%s)", loc.url, what, current.describe())
        return current


def list_leases(loc: StoreLocation) -> list[tuple[str, Lease]]:
    """Every lease in the store: ``(path relative to the store, lease)``."""
    found = []
    for top in ("staging", "layer-staging"):
        base = loc.path(top)
        if not loc.fs.exists(base):
            continue
        for path in sorted(loc.fs.find(base)):
            if path.rsplit("/", 1)[-1] == LEASE:
                rel = path[len(loc.root) + 1 :] if path.startswith(loc.root) else path
                lease = read_lease(loc, tuple(rel.split("/")))
                if lease is not None:
                    found.append((rel, lease))
    return found


def release_lease(loc: StoreLocation, *parts: str) -> None:
    """Drop this process's lease in the staging folder ``parts``, and the folder when
    nothing else is in it (a writer that found nothing to do leaves no trace)."""
    lease_at = (*parts, LEASE)
    current = read_lease(loc, lease_at)
    if current is not None and lease_state(current) == "mine":
        loc.remove(*lease_at)
    if loc.exists(*parts) and not loc.listdir(*parts):
        loc.remove(*parts)


def check_staging_free(loc: StoreLocation, *parts: str, force: bool = False) -> None:
    """:class:`LeaseHeldError` when another live writer (or, unless ``force``, one on another
    host) holds the lease in the staging folder ``parts``: its files must not be removed
    under it."""
    lease_at = (*parts, LEASE)
    current = read_lease(loc, lease_at)
    refused = ("alive",) if force else ("alive", "unknown")
    if current is not None and lease_state(current) in refused:
        raise LeaseHeldError(_held_error(loc, lease_at, current, f"{'/'.join(parts[1:])!r}"))


def clear_staging(loc: StoreLocation, *parts: str) -> None:
    """Remove the staging folder ``parts`` except a lease this process holds (a writer that
    replaces a domain keeps its lease); :class:`LeaseHeldError` when another live writer
    holds it."""
    lease_at = (*parts, LEASE)
    current = read_lease(loc, lease_at)
    state = None if current is None else lease_state(current)
    if current is not None and state in ("alive", "unknown"):
        raise LeaseHeldError(_held_error(loc, lease_at, current, f"staging {'/'.join(parts)}"))
    if state != "mine":
        loc.remove(*parts)
        return
    for entry in loc.listdir(*parts):
        if entry != LEASE:
            loc.remove(*parts, entry)

