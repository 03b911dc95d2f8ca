"""A comparison's life: its status (``status``) and every change of it (``transitions``).

queued -> running (``claim``) -> succeeded (``succeed``) or failed (``fail``);
running -> queued again when its worker died (``requeue_dead``), or failed for
good after too many attempts (``end_hopeless``); a finished one back to queued
to run again (``reset``). No other module writes a comparison's status.

Only the status is re-exported here: ``transitions`` reads the tables, which
themselves name the statuses, so it is imported as a submodule
(``from services.comparison_lifecycle import transitions``).
"""

from services.comparison_lifecycle.status import CLAIMABLE, FINAL, OPEN, ComparisonStatus

__all__ = ["CLAIMABLE", "FINAL", "OPEN", "ComparisonStatus"]
