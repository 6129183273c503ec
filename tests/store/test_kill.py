"""A writer killed with SIGKILL mid-write leaves an incomplete (not corrupt) store that a
rerun completes to the same content as an uninterrupted write."""

import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dstdata.store import open_store
from dstdata.validate import validate_store

CHILD = Path(__file__).with_name("kill_writer.py")


def _run(url: str) -> None:
    subprocess.run([sys.executable, str(CHILD), url, "d"], check=True, capture_output=True)


def _kill_after(url: str, line: str) -> None:
    with subprocess.Popen(
        [sys.executable, str(CHILD), url, "d"], stdout=subprocess.PIPE, text=True
    ) as proc:
        assert proc.stdout is not None
        for out in proc.stdout:
            if out.strip() == line:
                proc.send_signal(signal.SIGKILL)
                break
        proc.wait()
    assert proc.returncode == -signal.SIGKILL


@pytest.mark.parametrize("kill_at", ["start 0", "done 2", "start 5"])
def test_sigkill_then_resume_equals_uninterrupted(tmp_path: Path, kill_at: str) -> None:
    ref, url = str(tmp_path / "ref"), str(tmp_path / "killed")
    _run(ref)
    _kill_after(url, kill_at)

    findings = validate_store(url)
    assert [f.check for f in findings] == ["incomplete"], [str(f) for f in findings]
    assert findings[0].domain == "d"

    _run(url)
    assert validate_store(url, deep=True) == []
    a, b = open_store(ref).domain("d"), open_store(url).domain("d")
    assert a.frames.equals(b.frames)
    for name in a.array_names:
        for i in range(len(a)):
            np.testing.assert_array_equal(a.read(name, i), b.read(name, i))
