"""PostgreSQL: the typed models, engine and sessions, and the migrations runner.

Repositories (``services/recordings.py``, ``services/comparisons.py``) flush but
never commit: the boundary (a request, a task) owns the transaction.
"""
