"""Child process for the KITTI SIGKILL test: ingest ROOT into STORE through the real adapter,
printing progress after every decoded frame (argv: ROOT STORE SPLIT_FILE)."""

import sys
from pathlib import Path

from dstdata.ingest import ingest
from dstdata.sources import SourceOptions
from dstdata.sources.kitti import KittiSource
from dstdata.store import create_store

done = 0


def progress(n: int) -> None:
    global done
    done += n
    print(f"progress {done}", flush=True)


root, url, split = Path(sys.argv[1]), sys.argv[2], Path(sys.argv[3])
source = KittiSource(root, SourceOptions(split_file=split, depth="velodyne"))
ingest(source, create_store(url), "kitti", shard_frames=3, on_error="skip", progress=progress)
