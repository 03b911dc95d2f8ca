"""Batches: asking for many comparisons, recomputations or re-parses at once; running them.

Three kinds, one shape (a ``batches`` row and one ``batch_items`` row per unit
of work):

* ``compare``: a list of pairs, one new comparison each, with shared options;
* ``recompute``: a selection of the tenant's finished comparisons, run again
  with the current algorithm; each keeps its older results beside the new one
  (``comparison_results`` is keyed by comparison and algorithm version);
* ``reparse``: a selection of recordings whose arrays an older reader wrote,
  parsed again from the original.

``creating`` writes every row in the caller's transaction (bulk statements: a
10,000-pair batch is a handful of round trips) and returns the item ids to
publish after the commit; ``reading`` reads them back; ``items`` runs one
item; ``ending`` ends items and the batch, exactly once; ``sweep`` recovers
what the queue lost. A comparison item's comparison changes status only
through ``services.comparison_lifecycle``.
"""

from services.batches.creating import (
    CreatedBatch,
    create_compare_batch,
    create_compare_batch_of_selection,
    create_recompute_batch,
    create_reparse_batch,
    current_reader_versions,
)
from services.batches.ending import ItemOutcome
from services.batches.errors import BatchItemNotFound, BatchNotFound, BatchTooLarge, InvalidBatch
from services.batches.events import BATCH_COMPLETED, completed_event
from services.batches.items import RECORDING_GONE, run_batch_item
from services.batches.reading import BatchCounts, batch_counts, get_batch, list_batches
from services.batches.selections import ComparisonSelection, RecordingSelection
from services.batches.sweep import BatchSweepLimits, BatchSwept, sweep_batches
from services.comparison_lifecycle.transitions import TOO_MANY_ATTEMPTS

__all__ = [
    "BATCH_COMPLETED",
    "RECORDING_GONE",
    "TOO_MANY_ATTEMPTS",
    "BatchCounts",
    "BatchItemNotFound",
    "BatchNotFound",
    "BatchSweepLimits",
    "BatchSwept",
    "BatchTooLarge",
    "ComparisonSelection",
    "CreatedBatch",
    "InvalidBatch",
    "ItemOutcome",
    "RecordingSelection",
    "batch_counts",
    "completed_event",
    "create_compare_batch",
    "create_compare_batch_of_selection",
    "create_recompute_batch",
    "create_reparse_batch",
    "current_reader_versions",
    "get_batch",
    "list_batches",
    "run_batch_item",
    "sweep_batches",
]
