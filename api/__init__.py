"""The HTTP API (FastAPI). It turns requests into calls on ``services``.

``api.app:create_app`` builds the application; ``api.main:app`` is what uvicorn
serves. One module per feature (``recordings``, ``comparisons``, ``health``);
``problems`` maps every error to an RFC 9457 response.
"""
