"""Child process for the ingest SIGKILL test: prints progress after every decoded frame."""

import sys

from dstdata.ingest import ingest
from dstdata.store import create_store
from dstdata.testing import FakeSource

done = 0


def progress(n: int) -> None:
    global done
    done += n
    print(f"progress {done}", flush=True)


store = create_store(sys.argv[1])
ingest(FakeSource(30, sequences=3, size=(96, 48), fail=frozenset({4, 17})), store, "fake",
       shard_frames=3, on_error="skip", progress=progress)
