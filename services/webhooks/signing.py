"""Standard Webhooks signatures (``webhook-id``, ``webhook-timestamp``, ``webhook-signature``).

The HMAC is the ``standardwebhooks`` package's; this module only decides
which secrets sign: the current one and, for a grace period after a
rotation, the previous ones, so a receiver still holding an old secret keeps
verifying (the header lists one ``v1,...`` per secret, space separated).
"""

from __future__ import annotations

import base64
import secrets
from collections.abc import Sequence
from datetime import datetime

from standardwebhooks import Webhook

SECRET_PREFIX = "whsec_"
_SECRET_BYTES = 32


def new_secret() -> str:
    return SECRET_PREFIX + base64.b64encode(secrets.token_bytes(_SECRET_BYTES)).decode()


def signed_headers(
    *, secrets_: Sequence[str], msg_id: str, timestamp: datetime, body: bytes
) -> dict[str, str]:
    """The headers of one signed request; without secrets, no ``webhook-signature``."""
    headers = {
        "webhook-id": msg_id,
        "webhook-timestamp": str(int(timestamp.timestamp())),
        "content-type": "application/json",
    }
    if secrets_:
        headers["webhook-signature"] = " ".join(
            Webhook(secret).sign(msg_id, timestamp, body) for secret in secrets_
        )
    return headers
