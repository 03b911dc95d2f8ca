"""Blobs are written whole or not at all, and no key reaches outside the store."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from services.storage import BlobNotFound, InvalidBlobKey, LocalBlobStore, original_key


@pytest.fixture
def store(tmp_path: Path) -> LocalBlobStore:
    return LocalBlobStore(tmp_path / "blobs")


def _everything_under(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())


def test_a_stored_file_reads_back_byte_for_byte(store: LocalBlobStore, tmp_path: Path) -> None:
    source = tmp_path / "source.bin"
    source.write_bytes(os.urandom(3 * 2**20 + 17))
    key = original_key("ab" + "0" * 62)

    store.put_file(key, source)

    assert store.exists(key) and store.read_bytes(key) == source.read_bytes()
    with store.open(key) as blob:
        assert blob.read(5) == source.read_bytes()[:5]
    assert _everything_under(store.root) == [key]  # no temp file left beside it


def test_put_replaces_and_delete_removes(store: LocalBlobStore) -> None:
    store.put_bytes("arrays/x/ezc3d-1.7.2.npz", b"first")
    store.put_bytes("arrays/x/ezc3d-1.7.2.npz", b"second")
    assert store.read_bytes("arrays/x/ezc3d-1.7.2.npz") == b"second"

    store.delete("arrays/x/ezc3d-1.7.2.npz")
    store.delete("arrays/x/ezc3d-1.7.2.npz")  # a second delete is not an error
    assert not store.exists("arrays/x/ezc3d-1.7.2.npz")
    with pytest.raises(BlobNotFound):
        store.read_bytes("arrays/x/ezc3d-1.7.2.npz")


def test_a_failed_write_leaves_neither_the_blob_nor_a_temp_file(
    store: LocalBlobStore, tmp_path: Path
) -> None:
    store.put_bytes("originals/ab/abc", b"kept")
    with pytest.raises(FileNotFoundError):
        store.put_file("originals/ab/abc", tmp_path / "missing.bin")
    with pytest.raises(FileNotFoundError):
        store.put_file("originals/cd/cde", tmp_path / "missing.bin")

    assert store.read_bytes("originals/ab/abc") == b"kept"
    assert _everything_under(store.root) == ["originals/ab/abc"]


@pytest.mark.parametrize(
    "key",
    [
        "",
        "..",
        "../outside",
        "originals/../../outside",
        "originals/./ab",
        "/etc/passwd",
        "originals//ab",
        "originals/ab/",
        "originals\\ab",
        ".tmp-abc",
        "originals/ab/.hidden",
        "nul\x00byte",
        "x" * 513,
    ],
)
def test_keys_that_could_leave_the_store_are_refused(store: LocalBlobStore, key: str) -> None:
    with pytest.raises(InvalidBlobKey):
        store.put_bytes(key, b"no")
    with pytest.raises(InvalidBlobKey):
        store.exists(key)
    assert not (store.root.parent / "outside").exists()


def test_a_symlink_inside_the_store_cannot_lead_outside(
    store: LocalBlobStore, tmp_path: Path
) -> None:
    outside = tmp_path / "outside"
    outside.mkdir()
    store.root.mkdir(parents=True)
    (store.root / "originals").symlink_to(outside)

    with pytest.raises(InvalidBlobKey):
        store.put_bytes("originals/ab/abc", b"no")
    assert list(outside.iterdir()) == []
