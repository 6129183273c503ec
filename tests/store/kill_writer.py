"""Child process for the SIGKILL tests: writes domain ``name`` shard by shard, announcing each.

``python kill_writer.py URL NAME`` — rerunning it resumes an interrupted write; a domain that
is already committed is left alone (as the CLIs do).  The kill comes either from the parent
(on an announced line) or from inside the writer through ``DST_CRASHPOINT`` (see
:mod:`dstdata.store._crashpoints`).  The tests also call :func:`write` in-process for the
uninterrupted reference and the rerun.
"""

import sys

from dstdata.store import create_store, spec_for_frames
from dstdata.testing import make_frames


def write(url: str, name: str) -> None:
    frames = make_frames(24, sequences=3, size=(96, 48), semantic=True)
    spec = spec_for_frames(frames, shard_frames=3)
    store = create_store(url)
    if store.holds_plan(name, spec):  # as ingest/adjust do; drops a killed writer's leftovers
        print("committed", flush=True)
        return
    writer = store.domain_writer(name, spec)
    for shard in writer.pending_shards():
        print(f"start {shard}", flush=True)
        writer.write_shard(shard, [frames[i] for i in spec.shard_range(shard)])
        print(f"done {shard}", flush=True)
    writer.commit()
    print("committed", flush=True)


if __name__ == "__main__":
    write(sys.argv[1], sys.argv[2])
