"""The S3 backend beyond the shared contract: other hosts, large files, dead endpoints, settings.

Every test talks to moto's standalone server over real HTTP (``tests/s3server.py``).
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from pydantic import ValidationError

from devstack.servers import free_port
from services.settings import Settings
from services.storage import (
    BlobStoreUnavailable,
    LocalBlobStore,
    S3BlobStore,
    make_blob_store,
    original_key,
)
from tests.conftest import REPO
from tests.s3server import MotoS3

# Bounds against a hang, not speed targets: each is many times what the
# configured timeouts and retries add up to.
_HANG_BOUND_S = 60.0


def test_a_blob_stored_through_one_host_is_read_by_another_with_the_same_settings(
    moto_s3: MotoS3, tmp_path: Path
) -> None:
    settings = Settings.model_validate(moto_s3.environment(prefix="deployment-a"))
    api_host, worker_host = make_blob_store(settings), make_blob_store(settings)
    source = tmp_path / "upload.c3d"
    source.write_bytes(os.urandom(300_000))
    key = original_key(hashlib.sha256(source.read_bytes()).hexdigest())

    api_host.put_file(key, source)

    assert worker_host.exists(key)
    assert worker_host.read_bytes(key) == source.read_bytes()
    worker_host.delete(key)
    assert not api_host.exists(key)


def test_a_process_with_only_the_environment_shares_the_bucket(
    moto_s3: MotoS3, tmp_path: Path
) -> None:
    """A worker on another host: no shared directory, the store named by env alone."""
    ours = moto_s3.store(prefix="deployment-b")
    ours.put_bytes("arrays/abc/ezc3d-1.7.2.npz", b"parsed arrays")
    program = (
        "import hashlib, json\n"
        "from services.settings import get_settings\n"
        "from services.storage import make_blob_store\n"
        "store = make_blob_store(get_settings())\n"
        "data = store.read_bytes('arrays/abc/ezc3d-1.7.2.npz')\n"
        "store.put_bytes('arrays/abc/answer', hashlib.sha256(data).hexdigest().encode())\n"
        "print(json.dumps({'store': type(store).__name__}))\n"
    )
    environment = {
        "PATH": os.environ.get("PATH", ""),
        # An empty data directory of its own: nothing can come from a shared disk.
        "C3DSIM_DATA_DIR": str(tmp_path / "scratch"),
        **moto_s3.environment(prefix="deployment-b"),
    }

    done = subprocess.run(
        [sys.executable, "-c", program],
        cwd=REPO,
        env=environment,
        capture_output=True,
        text=True,
        timeout=_HANG_BOUND_S,
    )

    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout) == {"store": "S3BlobStore"}
    expected = hashlib.sha256(b"parsed arrays").hexdigest().encode()
    assert ours.read_bytes("arrays/abc/answer") == expected
    assert not (tmp_path / "scratch" / "blobs").exists()


def test_keys_live_under_the_prefix_and_foreign_objects_are_not_listed(
    moto_s3: MotoS3,
) -> None:
    store = moto_s3.store(prefix="/tenant-x/blobs/")  # slashes at either end are trimmed
    store.put_bytes("originals/ab/abc", b"one")
    client = moto_s3.client()
    client.put_object(Bucket=moto_s3.bucket, Key="tenant-x/blobs/originals/.partial", Body=b"")
    client.put_object(Bucket=moto_s3.bucket, Key="tenant-x/other/thing", Body=b"")

    raw = client.get_object(Bucket=moto_s3.bucket, Key="tenant-x/blobs/originals/ab/abc")

    assert raw["Body"].read() == b"one"
    assert [key for key, _ in store.iter_blobs()] == ["originals/ab/abc"]
    assert not moto_s3.store(prefix="tenant-x/other-blobs").exists("originals/ab/abc")


def test_a_large_file_goes_up_in_parts_and_reads_back_whole(
    moto_s3: MotoS3, tmp_path: Path
) -> None:
    # 5 MiB is the smallest part S3 (and moto) accepts.
    store = moto_s3.store(multipart_threshold_bytes=5 * 2**20)
    source = tmp_path / "large.c3d"
    source.write_bytes(os.urandom(11 * 2**20 + 5))

    store.put_file("originals/ef/efgh", source)

    head = moto_s3.client().head_object(
        Bucket=store.bucket, Key=store.object_key("originals/ef/efgh")
    )
    # A multipart object's ETag is "<md5 of the parts' md5s>-<number of parts>".
    assert head["ETag"].strip('"').endswith("-3")
    assert store.read_bytes("originals/ef/efgh") == source.read_bytes()
    uploads = moto_s3.client().list_multipart_uploads(Bucket=store.bucket, Prefix=store.prefix)
    assert uploads.get("Uploads", []) == []


def test_streams_closed_half_read_leave_the_connections_usable(moto_s3: MotoS3) -> None:
    # Against a keep-alive server (S3, MinIO) a connection pooled with the
    # rest of an object unread would hand that rest to the next request;
    # moto closes each connection, so here this asserts only that early
    # closes, many of them, leave the store working.
    store = moto_s3.store()
    data = os.urandom(4 * 2**20)
    store.put_bytes("originals/ab/abc", data)
    for _ in range(30):
        with store.open("originals/ab/abc") as blob:
            assert blob.read(10) == data[:10]
        assert store.exists("originals/ab/abc")
    assert store.read_bytes("originals/ab/abc") == data


def _read_in_child(store: S3BlobStore, key: str, queue: multiprocessing.Queue[object]) -> None:
    inherited = store._client is not None
    queue.put((inherited, store.read_bytes(key)))


def test_a_forked_child_makes_its_own_client(moto_s3: MotoS3) -> None:
    """Celery's prefork children inherit the parent's store: they must not share its sockets.

    moto closes every connection after its answer, so sharing cannot be seen
    on the wire here; what the child starts from can.
    """
    store = moto_s3.store()
    store.put_bytes("arrays/a/b", b"before the fork")  # the parent's client exists now
    context = multiprocessing.get_context("fork")
    queue: multiprocessing.Queue[object] = context.Queue()
    child = context.Process(target=_read_in_child, args=(store, "arrays/a/b", queue))

    child.start()
    answer = queue.get(timeout=_HANG_BOUND_S)
    child.join(_HANG_BOUND_S)

    assert answer == (False, b"before the fork") and child.exitcode == 0
    store.put_bytes("arrays/a/b", b"after the fork")
    assert store.read_bytes("arrays/a/b") == b"after the fork"


@pytest.mark.usefixtures("aws_credentials")
def test_an_unreachable_endpoint_fails_with_a_clear_error_not_a_hang() -> None:
    # Nothing listens on the port: each attempt is refused at once, and the
    # retries give up after their backoff.
    endpoint = f"http://127.0.0.1:{free_port()}"
    store = S3BlobStore(bucket="c3dsim", endpoint_url=endpoint, region="us-east-1")

    started = time.monotonic()
    with pytest.raises(BlobStoreUnavailable) as raised:
        store.put_bytes("originals/ab/abc", b"x")
    with pytest.raises(BlobStoreUnavailable):
        store.exists("originals/ab/abc")

    assert time.monotonic() - started < _HANG_BOUND_S
    message = str(raised.value)
    assert endpoint in message and "c3dsim" in message and "connect" in message.lower()


@pytest.fixture
def silent_server() -> Iterator[str]:
    """An endpoint that accepts connections and never answers (a hung proxy, a stuck server)."""
    with socket.create_server(("127.0.0.1", 0), backlog=64) as listener:
        yield f"http://127.0.0.1:{listener.getsockname()[1]}"


@pytest.mark.usefixtures("aws_credentials")
def test_a_server_that_never_answers_times_out_instead_of_hanging(silent_server: str) -> None:
    store = S3BlobStore(
        bucket="c3dsim",
        endpoint_url=silent_server,
        region="us-east-1",
        read_timeout_s=0.5,
        max_attempts=2,
    )

    started = time.monotonic()
    with pytest.raises(BlobStoreUnavailable, match=r"(?i)timeout|timed out"):
        store.read_bytes("originals/ab/abc")
    assert time.monotonic() - started < _HANG_BOUND_S


def test_a_missing_bucket_is_named_in_the_error(moto_s3: MotoS3) -> None:
    store = S3BlobStore(bucket="no-such-bucket", endpoint_url=moto_s3.endpoint_url)
    with pytest.raises(BlobStoreUnavailable, match=r"no-such-bucket.*NoSuchBucket"):
        store.put_bytes("originals/ab/abc", b"x")


def test_the_local_directory_stays_the_default(tmp_path: Path) -> None:
    store = make_blob_store(Settings.model_validate({"C3DSIM_DATA_DIR": str(tmp_path)}))
    assert isinstance(store, LocalBlobStore) and store.root == (tmp_path / "blobs").resolve()


@pytest.mark.parametrize(
    ("environment", "complaint"),
    [
        ({"C3DSIM_BLOB_BACKEND": "s3"}, "C3DSIM_S3_BUCKET"),
        ({"C3DSIM_BLOB_BACKEND": "s3", "C3DSIM_S3_BUCKET": ""}, "C3DSIM_S3_BUCKET"),
        (
            {"C3DSIM_BLOB_BACKEND": "s3", "C3DSIM_S3_BUCKET": "b", "C3DSIM_S3_PREFIX": "a/../b"},
            "C3DSIM_S3_PREFIX",
        ),
        (
            {
                "C3DSIM_BLOB_BACKEND": "s3",
                "C3DSIM_S3_BUCKET": "b",
                "C3DSIM_S3_ENDPOINT_URL": "minio:9000",
            },
            "C3DSIM_S3_ENDPOINT_URL",
        ),
        ({"C3DSIM_BLOB_BACKEND": "nfs"}, "C3DSIM_BLOB_BACKEND"),
    ],
)
def test_an_incomplete_s3_configuration_is_refused_at_start(
    environment: dict[str, str], complaint: str
) -> None:
    with pytest.raises(ValidationError, match=complaint):
        Settings.model_validate(environment)
