"""Child process for the SIGKILL test: writes a domain shard by shard, announcing each."""

import sys

from dstdata.store import create_store, spec_for_frames
from dstdata.testing import make_frames

url, name = sys.argv[1], sys.argv[2]
frames = make_frames(24, sequences=3, size=(96, 48), semantic=True)
spec = spec_for_frames(frames, shard_frames=3)
store = create_store(url)
writer = store.domain_writer(name, spec)
for shard in writer.pending_shards():
    print(f"start {shard}", flush=True)
    writer.write_shard(shard, [frames[i] for i in spec.shard_range(shard)])
    print(f"done {shard}", flush=True)
writer.commit()
print("committed", flush=True)
