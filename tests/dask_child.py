"""Driver process for the killed-driver Dask test: ingest on a running scheduler, printing
progress after every completed shard task (``python dask_child.py STORE SCHEDULER``)."""

import sys
import time

from dstdata.ingest import ingest
from dstdata.sources.base import FrameRef
from dstdata.store import create_store
from dstdata.testing import FakeSource
from dstdata.types import Frame


class SlowSource(FakeSource):
    """FakeSource taking 0.1 s a frame, so the driver is killed with tasks still to run."""

    def load(self, ref: FrameRef) -> Frame:
        time.sleep(0.1)
        return super().load(ref)


done = 0


def progress(n: int) -> None:
    global done
    done += n
    print(f"progress {done}", flush=True)


def source() -> FakeSource:
    return SlowSource(24, sequences=2, fail=frozenset({4}))


if __name__ == "__main__":
    res = ingest(source(), create_store(sys.argv[1]), "fake", shard_frames=3,
                 on_error="skip", progress=progress, scheduler=sys.argv[2])
    print(f"resumed {res.resumed}", flush=True)
