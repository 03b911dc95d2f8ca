"""Webhooks: endpoints a tenant registers, signed deliveries of events, and their retries.

Modules: ``endpoints`` (the registry), ``events`` (deliveries enqueued with the
status change that causes them), ``signing`` (Standard Webhooks), ``ssrf`` (the URL guard).
"""

from services.webhooks.endpoints import (
    EVENT_TYPES,
    UnknownEventType,
    WebhookNotFound,
    callback_secret,
    create_endpoint,
    delete_endpoint,
    get_endpoint,
    list_deliveries,
    list_endpoints,
    rotate_secret,
)
from services.webhooks.events import enqueue_comparison_deliveries
from services.webhooks.ssrf import AllowList, UnsafeURL, check_url

__all__ = [
    "EVENT_TYPES",
    "AllowList",
    "UnknownEventType",
    "UnsafeURL",
    "WebhookNotFound",
    "callback_secret",
    "check_url",
    "create_endpoint",
    "delete_endpoint",
    "enqueue_comparison_deliveries",
    "get_endpoint",
    "list_deliveries",
    "list_endpoints",
    "rotate_secret",
]
