"""Where uploads and parsed arrays live: blob storage and upload streaming."""

from services.storage.blobs import (
    BlobNotFound,
    BlobStore,
    InvalidBlobKey,
    LocalBlobStore,
    original_key,
)
from services.storage.uploads import Upload, UploadTooLarge, receive_upload

__all__ = [
    "BlobNotFound",
    "BlobStore",
    "InvalidBlobKey",
    "LocalBlobStore",
    "Upload",
    "UploadTooLarge",
    "original_key",
    "receive_upload",
]
