"""The HTTP API (FastAPI). It turns requests into calls on ``services``.

Not built yet: it arrives with issue 3 (upload, queue, poll).
"""
