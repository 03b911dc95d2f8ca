"""The queue adapter: the Celery app both sides build, and the Redis transport under it.

``api`` publishes through it and ``worker`` consumes through it; the domain
(``services``) never sees a task or a message.
"""
