"""Reading a frames table must not abort the process at exit (issue 13, item 1).

``pq.read_table(io.BytesIO(data))`` left an Arrow thread releasing Python-owned memory after
interpreter shutdown had begun: ``terminate called without an active exception``, exit 134,
in a few percent to half of the runs depending on load.  A fresh interpreter per run is the
only way to see it, so the script runs 16 times (two at a time) and every run must exit 0
with an empty stderr (the cause itself is guarded deterministically by the second test; 16
runs were 50 until the suite's time mattered: at the old failure rate, a few percent to
half, 16 runs still see it with probability 0.4–1).
"""

from __future__ import annotations

import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from dstdata.store import Store

RUNS = 16

SCRIPT = """
import sys
import dstdata
d = dstdata.open_store(sys.argv[1]).domain("fake")
t = d.frames
print(t.num_rows, d.row(3)["frame_key"], d.read("depth", 3).shape)
"""


def _run(url: str) -> tuple[int, str, str]:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    p = subprocess.run(
        [sys.executable, "-c", SCRIPT, url], capture_output=True, text=True, env=env
    )
    return p.returncode, p.stdout, p.stderr


def test_fresh_interpreters_exit_cleanly(filled_store: Store) -> None:
    url = filled_store.url
    expected = f"10 {filled_store.domain('fake').row(3)['frame_key']} "
    with ThreadPoolExecutor(max_workers=2) as pool:
        results = list(pool.map(_run, [url] * RUNS))
    bad = [(i, rc, err[-300:]) for i, (rc, _, err) in enumerate(results) if rc != 0 or err]
    assert not bad, f"{len(bad)} of {RUNS} runs failed: {bad[:3]}"
    assert all(out.startswith(expected) for _, out, _ in results), results[0][1]


def test_no_arrow_parse_of_python_memory_left_in_the_package() -> None:
    """The abort came from handing Python bytes to Arrow's reader; only arrowio may parse."""
    root = Path(__file__).resolve().parents[2]
    offenders = []
    for pkg in ("dstdata", "dsttrain"):
        for path in (root / pkg).rglob("*.py"):
            text = path.read_text()
            for needle in ("read_table(io.BytesIO", "read_table(pa.BufferReader", "py_buffer("):
                if needle in text and path.name != "arrowio.py":
                    offenders.append(f"{path.relative_to(root)}: {needle}")
    assert not offenders, offenders
