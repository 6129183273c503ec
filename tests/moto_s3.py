"""moto's S3 server for the tests that need an object store (s3fs over real HTTP).

Importable from any test module (``tests/`` is on ``sys.path`` through its conftest).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import pytest


def drop_s3_instances() -> None:
    """Forget every cached s3fs instance, closing the HTTP sessions of the asynchronous
    ones Zarr made in its event loop (s3fs closes only the synchronous ones itself)."""
    import s3fs
    from zarr.core.sync import sync

    for fs in list(s3fs.S3FileSystem._cache.values()):
        creator = getattr(fs, "_s3creator", None)
        if fs.asynchronous and creator is not None:
            sync(creator.__aexit__(None, None, None))
            fs._s3 = fs._s3creator = None
    s3fs.S3FileSystem.clear_instance_cache()


@contextmanager
def moto_s3(mp: pytest.MonkeyPatch, *buckets: str) -> Iterator[dict[str, str]]:
    """A moto S3 server on a free local port with ``buckets`` created; credentials and
    endpoint set in the environment through ``mp`` (as s3fs/botocore read them on a real
    deployment).  Yields that environment; on exit forgets the cached s3fs instances (none
    stays bound to a stopped endpoint) and stops the server."""
    moto_server = pytest.importorskip("moto.server")
    boto3 = pytest.importorskip("boto3")
    pytest.importorskip("s3fs")
    server = moto_server.ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    server.start()
    try:
        host, port = server.get_host_and_port()
        env = {"AWS_ACCESS_KEY_ID": "test", "AWS_SECRET_ACCESS_KEY": "test",
               "AWS_DEFAULT_REGION": "us-east-1", "AWS_ENDPOINT_URL": f"http://{host}:{port}"}
        for k, v in env.items():
            mp.setenv(k, v)
        drop_s3_instances()  # none bound to another endpoint
        client = boto3.client("s3", endpoint_url=env["AWS_ENDPOINT_URL"])
        for bucket in buckets:
            client.create_bucket(Bucket=bucket)
        yield env
    finally:
        drop_s3_instances()
        server.stop()
