"""c3dsim domain code: reading C3D recordings, comparing them, and what is stored of them.

Nothing in here knows HTTP, Celery, Redis or an HTTP client: ``api`` and ``worker``
call into it, and the adapters (``broker``, ``cli``, ``client``, ``devstack``) sit
outside it. ``make lint`` (lint-imports, contracts in pyproject.toml) checks this.
"""
