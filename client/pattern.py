"""Recording metadata from where a file sits: ``{subject}/{session}/{trial}.c3d``.

A pattern is matched against the whole path of a file relative to the ingest
root, with ``/`` between folders, whatever the operating system. In it:

- ``{subject}``, ``{session}``, ``{trial}``: one or more characters within a
  folder or file name, stored as the recording's field of that name;
- ``{tag}``: the same, added to the recording's tags (may appear several times);
- ``{_}`` or ``*``: any characters within a name, not stored;
- ``**/``: any number of folders, none included;
- anything else: literal text, matched regardless of case (``.c3d`` matches
  ``.C3D``: systems disagree on the extension's case).

A placeholder that appears twice must match the same text both times.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any, Final

FIELDS: Final = ("subject", "session", "trial")
TAG: Final = "tag"
IGNORED: Final = "_"
PLACEHOLDERS: Final = (*FIELDS, TAG, IGNORED)
_TOKEN: Final = re.compile(r"\*\*/|\*|\{([^{}]*)\}|[{}]")


class PatternError(ValueError):
    """The pattern cannot be used (unknown placeholder, stray brace)."""


@dataclass(frozen=True, slots=True)
class PathPattern:
    text: str
    _regex: re.Pattern[str]
    _groups: tuple[tuple[str, str], ...]  # (regex group name, placeholder)

    @classmethod
    def parse(cls, text: str) -> PathPattern:
        if not text.strip():
            raise PatternError("the pattern is empty")
        regex: list[str] = []
        groups: list[tuple[str, str]] = []
        position = 0
        for token in _TOKEN.finditer(text):
            regex.append(re.escape(text[position : token.start()]))
            position = token.end()
            raw = token.group(0)
            if raw == "**/":
                regex.append(r"(?:[^/]+/)*")
            elif raw == "*":
                regex.append(r"[^/]*")
            elif raw in ("{", "}"):
                raise PatternError(f"unbalanced '{raw}' at character {token.start() + 1}")
            else:
                name = (token.group(1) or "").strip()
                if name not in PLACEHOLDERS:
                    known = ", ".join("{" + p + "}" for p in PLACEHOLDERS)
                    raise PatternError(f"unknown placeholder {raw} (known: {known}, *, **/)")
                if name == IGNORED:
                    regex.append(r"[^/]+?")
                else:
                    group = f"g{len(groups)}"
                    groups.append((group, name))
                    regex.append(f"(?P<{group}>[^/]+?)")
        regex.append(re.escape(text[position:]))
        return cls(text, re.compile("".join(regex), re.IGNORECASE), tuple(groups))

    @property
    def placeholders(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(name for _, name in self._groups))

    def metadata(self, relative_path: str) -> dict[str, Any] | None:
        """The upload metadata the path gives (``subject``..., ``tags``); None: no match."""
        found = self._regex.fullmatch(relative_path)
        if found is None:
            return None
        out: dict[str, Any] = {}
        tags: list[str] = []
        for group, name in self._groups:
            value = found.group(group)
            if name == TAG:
                if value not in tags:
                    tags.append(value)
            elif out.setdefault(name, value) != value:
                return None  # {subject} twice, with two different names
        if tags:
            out["tags"] = tags
        return out
