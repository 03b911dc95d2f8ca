"""How fast the ``c3dsim`` command starts: ``--help`` and a one-off ``compare``.

    python benchmarks/bench_cli.py [--repeat N] [REF.c3d CAND.c3d]

Each command runs as a user runs it, a new process of the installed ``c3dsim``
script, warm caches (page cache, ``__pycache__``, numba's on-disk cache: one
unmeasured run of each first). The commands run without
PYTHONDONTWRITEBYTECODE, which this project's shells set: with it no run ever
finds its bytecode cached, and each pays for compiling every module it imports
(1.8 s of compile() in a profiled compare on this machine), which is not a
warm start. Wall time per run is measured around the subprocess; runs of the
commands alternate so that machine noise hits each alike, and the medians of
``--repeat`` rounds are shown, with the baseline ``python -c pass`` (the
interpreter's own start) measured in the same rounds, and each command's
median as a multiple of it.

Beside them, for comparison in the same rounds, the same ``compare`` on the
kernel's compiled engine (``warm_up()`` first, as the CLI did before it ran on
numpy): what numba's import and kernel load cost a one-off comparison. The
files default to a pair of the corpus (C3DSIM_CORPUS, default ../shared/c3d)
under 1 MB each.

Targets (issue 10): ``--help`` <= 0.3 s, ``compare`` of two files under 1 MB
<= 1.5 s. The machine's load average is printed beside them: the numbers mean
little on a machine that other work keeps busy.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
CORPUS = Path(os.environ.get("C3DSIM_CORPUS", REPO.parent / "shared" / "c3d"))
SAMPLE = "kineticstoolkit/data/c3d_test_suite/Sample01"
FILES = (f"{SAMPLE}/Eb015pi.c3d", f"{SAMPLE}/Eb015vr.c3d")
TARGETS_S = {"c3dsim --help": 0.3, "c3dsim compare": 1.5}


def _c3dsim() -> str:
    # The console script beside this interpreter (the venv's), as `make` installs it.
    beside = Path(sys.executable).with_name("c3dsim")
    found = str(beside) if beside.exists() else shutil.which("c3dsim")
    if found is None:
        raise SystemExit("the c3dsim command is not installed (pip install -e .)")
    return found


# The same comparison with the compiled kernel loaded first (a main guard: the
# reader's fork server imports __main__ again).
_ON_NUMBA = (
    "if __name__ == '__main__':\n"
    "    import sys\n"
    "    from services.indicators import warm_up\n"
    "    warm_up()\n"
    "    import cli\n"
    "    sys.exit(cli.main(sys.argv[1:]))\n"
)


def _environment() -> dict[str, str]:
    # Bytecode is written (and so, after the first run, read): a user's warm start.
    return {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}


def _wall_s(command: list[str]) -> float:
    started = time.perf_counter()
    subprocess.run(command, check=True, stdout=subprocess.DEVNULL, cwd=REPO, env=_environment())
    return time.perf_counter() - started


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("files", nargs="*", type=Path, help="REF.c3d CAND.c3d")
    parser.add_argument("--repeat", type=int, default=9)
    args = parser.parse_args(argv)
    files = args.files or [CORPUS / name for name in FILES]
    if len(files) != 2:
        parser.error("give two files, or none for the default pair")
    c3dsim = _c3dsim()
    commands = {
        "python -c pass": [sys.executable, "-c", "pass"],
        "c3dsim --help": [c3dsim, "--help"],
        "c3dsim compare": [c3dsim, "compare", *map(str, files)],
        "compare on numba": [sys.executable, "-c", _ON_NUMBA, "compare", *map(str, files)],
    }
    for command in commands.values():
        _wall_s(command)  # warm every cache; not measured
    times: dict[str, list[float]] = {name: [] for name in commands}
    load_before = os.getloadavg()
    for _ in range(args.repeat):
        for name, command in commands.items():
            times[name].append(_wall_s(command))
    load_after = os.getloadavg()

    sizes = ", ".join(f"{path.name} {path.stat().st_size / 1e6:.2f} MB" for path in files)
    print(f"files: {sizes}; {args.repeat} rounds")
    baseline = statistics.median(times["python -c pass"])
    print(f"{'command':<18} {'median s':>9} {'min s':>7} {'x python':>9} {'target s':>9}  met")
    for name, runs in times.items():
        median = statistics.median(runs)
        target = TARGETS_S.get(name)
        met = "" if target is None else ("yes" if median <= target else "NO")
        print(
            f"{name:<18} {median:>9.3f} {min(runs):>7.3f} {median / baseline:>9.1f} "
            f"{'' if target is None else format(target, '.1f'):>9}  {met}"
        )
    on_numpy, on_numba = (
        statistics.median(times[k]) for k in ("c3dsim compare", "compare on numba")
    )
    print(
        "numba's import and kernel load, saved by compare's numpy engine: "
        f"{on_numba - on_numpy:.3f} s"
    )
    print(
        "load average "
        + " ".join(f"{x:.2f}" for x in load_before)
        + " before, "
        + " ".join(f"{x:.2f}" for x in load_after)
        + f" after, on {os.cpu_count()} CPUs"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
