"""c3dsim domain code: reading C3D recordings and comparing them.

Nothing in here knows about HTTP or Celery; ``api`` and ``worker`` call into it.
"""
