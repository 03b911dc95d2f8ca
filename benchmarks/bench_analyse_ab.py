"""``analyse`` alone, this tree against another commit, in the same run: the worker's floor.

    python benchmarks/bench_analyse_ab.py [--against e082596] [--runs 300] [--rounds 4] [--stored]

The worker's in-process cost of one comparison: ``analyse`` with default
options on bench_service.py's stored pair (two 600-frame x 50-marker synthetic
recordings), after ``warm_up`` (the compiled kernel, as the worker runs it).
``--against`` is exported with ``git archive`` into a temporary directory (no
worktree, nothing checked out), and each round runs one fresh interpreter per
tree, alternately, so that a busy machine weighs on both alike. Each prints the
median CPU time (``time.process_time``) of ``--runs`` calls; the report is the
median over the rounds of each tree and the ratio of the two. ``--stored`` times
what the worker does instead: the analysis and the JSON it stores (a tree whose
``Analysis`` writes its own JSON need not build the result's model).

bench_service.py prints the same floor for the tree it runs in; this compares
two trees. Not part of the test suite: it asserts nothing, it prints.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tarfile
import tempfile
from io import BytesIO
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent

# Run in the tree under test (its own services on sys.path first); the main
# guard because the C3D reader's fork server imports __main__ again.
_CHILD = """
import sys
sys.path.insert(0, {tree!r})
if __name__ == "__main__":
    import statistics, time
    from pathlib import Path
    from services.analysis.pipeline import analyse, analyse_with_curves
    from services.c3d import read_c3d
    from services.indicators import warm_up
    from services.options import parse_options

    def stored(reference, candidate, options):
        # What the worker computes and writes: the analysis and its JSON (a tree
        # whose Analysis writes its own JSON may never build the result's model).
        analysed = analyse_with_curves(reference, candidate, options)
        write = getattr(analysed, "to_json", None)
        return write() if write is not None else analysed.result.to_json()

    step = stored if {stored!r} else analyse
    reference, candidate = read_c3d(Path({first!r})), read_c3d(Path({second!r}))
    warm_up()
    options = parse_options(None)
    for _ in range(20):
        step(reference, candidate, options)
    times = []
    for _ in range({runs}):
        began = time.process_time()
        step(reference, candidate, options)
        times.append((time.process_time() - began) * 1000.0)
    print(statistics.median(times))
"""


def export(commit: str, into: Path) -> Path:
    """The files of ``commit`` under ``into`` (``git archive``: no checkout, no worktree)."""
    archive = subprocess.run(
        ["git", "archive", commit], cwd=REPO, capture_output=True, check=True
    ).stdout
    with tarfile.open(fileobj=BytesIO(archive)) as tar:
        tar.extractall(into, filter="data")
    return into


def median_ms(tree: Path, pair: list[Path], runs: int, stored: bool) -> float:
    code = _CHILD.format(
        tree=str(tree), first=str(pair[0]), second=str(pair[1]), runs=runs, stored=stored
    )
    done = subprocess.run(
        [sys.executable, "-c", code], cwd=tree, capture_output=True, text=True, check=True
    )
    return float(done.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--against", default="e082596", help="the commit to compare with")
    parser.add_argument("--runs", type=int, default=300, help="calls timed per interpreter")
    parser.add_argument("--rounds", type=int, default=4, help="interpreters per tree")
    parser.add_argument(
        "--stored",
        action="store_true",
        help="time what the worker does: the analysis and its stored JSON, not analyse()",
    )
    args = parser.parse_args()

    sys.path.insert(0, str(REPO / "benchmarks"))
    from bench_service import make_recordings

    with tempfile.TemporaryDirectory() as scratch:
        root = Path(scratch)
        pair = make_recordings(root, 2)
        other = export(args.against, root / "against")
        found: dict[str, list[float]] = {"this tree": [], args.against: []}
        for _ in range(args.rounds):
            found["this tree"].append(median_ms(REPO, pair, args.runs, args.stored))
            found[args.against].append(median_ms(other, pair, args.runs, args.stored))
    this, then = (statistics.median(found[k]) for k in ("this tree", args.against))
    for name, values in found.items():
        rounds = ", ".join(f"{v:.2f}" for v in values)
        what = "analysis and its stored JSON" if args.stored else "analyse"
        print(f"{name:>12}: {statistics.median(values):.2f} ms of CPU per {what} ({rounds})")
    print(f"ratio this tree / {args.against}: {this / then:.2f}")


if __name__ == "__main__":
    main()
