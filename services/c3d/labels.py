"""Marker labels as people write them, and the keys that pair markers across files.

Two files of one movement rarely spell their labels identically: ``LASI`` in one,
``Ben:LASI `` or ``lasi`` in another. The match key is the trimmed, case-folded
label with a subject prefix (everything up to the first ``:``) removed, unless
removing it would make two labels of the file equal (two subjects in one file):
those keep their prefix. Labels that are still equal get ``#2``, ``#3``... in
file order, so the k-th ``LASI`` of one file pairs with the k-th of the other;
they are never merged.
"""

from __future__ import annotations

import re
from collections import Counter, defaultdict
from collections.abc import Sequence

_UNLABELLED = re.compile(r"^\*\d+$")


def strip_prefix(label: str) -> tuple[str, str]:
    """Split ``"Name:LASI"`` into ``("Name", "LASI")``; no prefix gives ``("", label)``."""
    prefix, sep, rest = label.partition(":")
    if not sep or not rest.strip():
        return "", label
    return prefix.strip(), rest.strip()


def is_unlabelled(label: str) -> bool:
    """Vicon writes points it could not label as ``*0``, ``*41``..."""
    return bool(_UNLABELLED.match(strip_prefix(label.strip())[1]))


def match_keys(labels: Sequence[str]) -> tuple[str, ...]:
    """The key of each label, unique within ``labels``, in the same order."""
    full = [label.strip().casefold() for label in labels]
    split = [strip_prefix(label) for label in full]
    prefixes: dict[str, set[str]] = defaultdict(set)
    for prefix, rest in split:
        prefixes[rest].add(prefix)
    base = [
        rest if len(prefixes[rest]) == 1 else label
        for label, (_, rest) in zip(full, split, strict=True)
    ]
    seen: Counter[str] = Counter()
    keys = []
    for key in base:
        seen[key] += 1
        keys.append(key if seen[key] == 1 else f"{key}#{seen[key]}")
    return tuple(keys)
