"""The Celery worker. It turns queue messages into calls on ``services``.

``worker.app:celery_app`` is the app; ``worker.comparisons`` holds the task.
"""
