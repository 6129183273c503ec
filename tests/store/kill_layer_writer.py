"""Child process for the layer SIGKILL test: writes layer pred/k shard by shard, announcing
each.  The domain (24 frames, shards of 3) is written first when the store lacks it.  With
``hold`` it takes the layer's lease and waits to be killed."""

import sys
import time

import numpy as np

from dstdata.store import create_store, spec_for_frames, write_frames
from dstdata.testing import make_frames

url = sys.argv[1]
store = create_store(url)
if "d" not in store.domains:
    frames = make_frames(24, sequences=3, size=(32, 16))
    write_frames(store, "d", frames, spec=spec_for_frames(frames, shard_frames=3))
domain = store.domain("d")
values = np.random.default_rng(7).uniform(0, 80, (24, 16, 32)).astype(np.float16)
writer = domain.layer_writer("pred/k", np.float16, attrs={"producer": "kill_layer_writer"})
if sys.argv[2:] == ["hold"]:  # keep the layer's lease until killed
    print("holding", flush=True)
    time.sleep(120)
for shard in writer.pending_shards():
    print(f"start {shard}", flush=True)
    writer.write_shard(
        shard, values[writer.shard_range(shard).start : writer.shard_range(shard).stop]
    )
    print(f"done {shard}", flush=True)
writer.commit({"frames": 24})
print("committed", flush=True)
