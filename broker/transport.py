"""The Redis transport the queue uses: kombu's, minus two ways to die on a lost connection.

kombu 5.7: when Redis goes away while a worker holds unacknowledged messages
(``acks_late``: any task running or prefetched), Celery's consumer drops the
channel's transport, then (1) closing the channel tries to put those messages
back in the queue, and (2) a task that finishes afterwards acknowledges its
message on that channel. Both find no connection and raise ``AttributeError``,
which Celery reports as an "Unrecoverable error": the worker exits instead of
reconnecting. Here both are skipped when the channel has no connection left:
the messages stay in Redis's unacknowledged set and come back after the
visibility timeout, to a task that finds its comparison finished (or to the
sweeper, ``services.sweeper``, well before that).

Named by ``broker_transport`` (``broker.transport:Transport``) in ``make_celery``.
"""

from __future__ import annotations

from typing import Any

from kombu.transport import redis


class QoS(redis.QoS):
    def _connection_lost(self) -> bool:
        return getattr(self.channel.connection, "client", None) is None

    def restore_unacked(self, client: Any = None) -> Any:
        if client is None and self._connection_lost():
            self._delivered.clear()
            return None
        return super().restore_unacked(client)  # type: ignore[no-untyped-call]

    def ack(self, delivery_tag: Any) -> None:
        if self._connection_lost():
            self._delivered.pop(delivery_tag, None)
            return
        super().ack(delivery_tag)  # type: ignore[no-untyped-call]

    def reject(self, delivery_tag: Any, requeue: bool = False) -> None:
        if self._connection_lost():
            self._delivered.pop(delivery_tag, None)
            return
        super().reject(delivery_tag, requeue=requeue)  # type: ignore[no-untyped-call]


class Channel(redis.Channel):
    QoS = QoS


class Transport(redis.Transport):
    Channel = Channel
