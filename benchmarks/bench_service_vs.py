"""bench_service.py in this checkout and in another, alternately: the ratio of their CPU.

    python benchmarks/bench_service_vs.py --against DIR [--rounds 5] [-- BENCH_SERVICE_ARGS]

``DIR`` is another checkout of c3dsim (an older commit: ``git worktree add DIR
e082596``) with its own virtual environment in ``DIR/.venv`` (its own
dependencies: made as that commit's README says). Each round runs this
checkout's ``benchmarks/bench_service.py`` once in each tree, in alternating
order (A B, then B A, ...), each with its own interpreter and the same
arguments (default ``--comparisons 1000 --poll-ms 0``: the ``Prefer: wait``
variant only). The script is this checkout's in both, copied into ``DIR``
for the run (it measures any checkout with the same stack layout) and removed.

Why alternate: on this shared machine the speed moves by a third within
minutes (the ``analyse`` floor each run prints moved 2.4 -> 3.8 ms in one
session), so one run of each says little. The report gives every run, the
median of each tree's service CPU per comparison, the ratio of the medians,
and each round's own ratio (a round's two runs are minutes apart at most).

Not part of the test suite: it asserts nothing, it prints.
"""

from __future__ import annotations

import argparse
import re
import shutil
import statistics
import subprocess
import sys
import uuid
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
SCRIPT = REPO / "benchmarks" / "bench_service.py"
_SERVICE = re.compile(r"^cpu\s+service ([\d.]+) ms per comparison \((.*)\)$", re.M)
_FLOOR = re.compile(r"^floor\s+analyse\(\) alone: ([\d.]+) ms", re.M)
_RATE = re.compile(r"^throughput\s+([\d.]+) comparisons/s", re.M)
_P50 = re.compile(r"POST -> seen succeeded: p50 ([\d.]+) ms", re.M)


@dataclass(frozen=True, slots=True)
class Run:
    tree: str
    service_ms: float
    parts: str
    floor_ms: float
    per_s: float
    p50_ms: float


def run_once(tree: str, python: Path, script: Path, args: list[str]) -> Run:
    done = subprocess.run(
        [str(python), str(script), *args],
        cwd=script.parent.parent,
        capture_output=True,
        text=True,
        check=False,
    )
    out = done.stdout
    service = _SERVICE.search(out)
    if done.returncode != 0 or service is None:
        raise SystemExit(
            f"{tree}: bench_service.py failed ({done.returncode}):\n{out}\n{done.stderr}"
        )
    return Run(
        tree=tree,
        service_ms=float(service.group(1)),
        parts=service.group(2),
        floor_ms=float(_match(_FLOOR, out)),
        per_s=float(_match(_RATE, out)),
        p50_ms=float(_match(_P50, out)),
    )


def _match(pattern: re.Pattern[str], text: str) -> str:
    found = pattern.search(text)
    if found is None:
        raise SystemExit(f"bench_service.py printed no line matching {pattern.pattern}")
    return found.group(1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--against", type=Path, required=True, help="the other checkout")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("bench_args", nargs="*", help="after --: bench_service.py's arguments")
    args = parser.parse_args()
    bench_args = args.bench_args or ["--comparisons", "1000", "--poll-ms", "0"]
    other = args.against.resolve()
    other_python = other / ".venv" / "bin" / "python"
    if not other_python.is_file() or not (other / "tests" / "e2e" / "stack.py").is_file():
        raise SystemExit(f"{other} needs .venv/bin/python and tests/e2e/stack.py")
    copy = other / "benchmarks" / f"bench_service_vs_{uuid.uuid4().hex[:8]}.py"
    shutil.copyfile(SCRIPT, copy)
    trees = {"this": (Path(sys.executable), SCRIPT), "other": (other_python, copy)}
    runs: list[Run] = []
    try:
        for round_ in range(args.rounds):
            order = ["this", "other"] if round_ % 2 == 0 else ["other", "this"]
            for tree in order:
                python, script = trees[tree]
                found = run_once(tree, python, script, bench_args)
                runs.append(found)
                print(
                    f"round {round_ + 1} {tree:5}  service {found.service_ms:6.2f} ms "
                    f"({found.parts}); {found.per_s:.1f}/s, p50 {found.p50_ms:.1f} ms; "
                    f"analyse floor {found.floor_ms:.2f} ms",
                    flush=True,
                )
    finally:
        copy.unlink(missing_ok=True)
    report(runs, other)


def report(runs: list[Run], other: Path) -> None:
    mine = [r.service_ms for r in runs if r.tree == "this"]
    theirs = [r.service_ms for r in runs if r.tree == "other"]
    ratios = [a / b for a, b in zip(mine, theirs, strict=True)]
    print(f"this  {REPO}: median {statistics.median(mine):.2f} ms (of {len(mine)} runs)")
    print(f"other {other}: median {statistics.median(theirs):.2f} ms (of {len(theirs)} runs)")
    print(
        f"ratio of the medians {statistics.median(mine) / statistics.median(theirs):.3f}; "
        f"each round's own ratio: {', '.join(f'{r:.3f}' for r in ratios)} "
        f"(median {statistics.median(ratios):.3f}, max {max(ratios):.3f})"
    )


if __name__ == "__main__":
    main()
