"""The Celery worker. It turns queue messages into calls on ``services``.

Not built yet: it arrives with issue 3.
"""
