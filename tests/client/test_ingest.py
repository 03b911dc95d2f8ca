"""``c3dsim ingest`` against the real stack: the whole corpus, reruns, a kill and a resume."""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from cli import main
from client import C3DSimClient, Recording
from client.pattern import PathPattern, PatternError
from tests.client.conftest import CANDIDATE, FAST_BACKOFF, REFERENCE, c3d_files
from tests.conftest import CORPUS, REPO
from tests.e2e.stack import Stack

# The corpus ingest may take a while on two busy cores; generous, so that only
# a hang fails it.
INGEST_TIMEOUT_S = 900
KILL_AFTER_STORED = 25
THIRD = REFERENCE.with_name("Eb015vi.c3d")


@dataclass
class Run:
    exit_code: int
    summary: dict[str, Any]
    elapsed_s: float


def ingest(url: str, key: str, root: Path, *options: str) -> Run:
    """``c3dsim ingest ... --json`` in this process; its exit code and summary."""
    out = io.StringIO()
    started = time.monotonic()
    with contextlib.redirect_stdout(out):
        code = main(
            ["ingest", str(root), "--url", url, "--key", key, "--json", "--quiet", *options]
        )
    elapsed = time.monotonic() - started
    return Run(code, json.loads(out.getvalue()) if out.getvalue() else {}, elapsed)


def stored(stack: Stack, key: str) -> list[Recording]:
    with C3DSimClient(stack.url, key, backoff=FAST_BACKOFF) as c3dsim:
        return list(c3dsim.list_recordings(page_size=500))


def paths(entries: list[dict[str, Any]]) -> set[str]:
    return {entry["path"] for entry in entries}


@pytest.fixture(scope="module")
def corpus_key(new_tenant_key: Callable[[str], str]) -> str:
    return new_tenant_key("ingest-once")


@pytest.fixture(scope="module")
def first_run(stack: Stack, corpus_key: str, report: Callable[[str], None]) -> Run:
    """The whole corpus, ingested once without interruption."""
    run = ingest(stack.url, corpus_key, CORPUS, "--jobs", "4")
    counts = run.summary["counts"]
    megabytes = sum(p.stat().st_size for p in c3d_files(CORPUS)) / 2**20
    report(
        f"c3dsim ingest of the corpus ({counts['uploaded'] + counts['rejected']} files, "
        f"{megabytes:.0f} MiB): {run.elapsed_s:.1f} s; {counts}"
    )
    return run


@pytest.mark.timeout(INGEST_TIMEOUT_S)
def test_every_corpus_file_is_uploaded_or_rejected_with_its_reason(
    first_run: Run, stack: Stack, corpus_key: str
) -> None:
    summary = first_run.summary
    files = c3d_files(CORPUS)
    counts = summary["counts"]
    assert first_run.exit_code == 0, summary
    assert summary["files_found"] == len(files)
    assert counts["failed"] == 0, summary["failed"]
    assert counts["not_done"] == 0
    assert counts["uploaded"] + counts["skipped"] + counts["rejected"] == len(files)
    # Every path once, and exactly the corpus's C3D files (INDEX.tsv and the rest ignored).
    listed = [*summary["uploaded"], *summary["skipped"], *summary["rejected"]]
    assert sorted(e["path"] for e in listed) == sorted(
        p.relative_to(CORPUS).as_posix() for p in files
    )
    for entry in summary["rejected"]:
        assert entry["reason"].strip(), entry
        assert 400 <= entry["status"] < 500 and entry["code"], entry
    # The service holds exactly the bytes reported stored, each once.
    recordings = stored(stack, corpus_key)
    reported = {e["sha256"] for e in [*summary["uploaded"], *summary["skipped"]]}
    assert len(recordings) == len({r.sha256 for r in recordings}) == len(reported)
    assert {r.sha256 for r in recordings} == reported
    assert not reported & {e["sha256"] for e in summary["rejected"]}
    by_id = {str(r.id): r for r in recordings}
    for entry in summary["uploaded"]:
        assert by_id[entry["recording_id"]].filename == entry["path"]
    # Same bytes at two paths are stored once; the second path says whose they are.
    for entry in summary["skipped"]:
        assert entry.get("duplicate_of") in paths(summary["uploaded"]), entry


@pytest.mark.timeout(INGEST_TIMEOUT_S)
def test_a_second_run_uploads_nothing(first_run: Run, stack: Stack, corpus_key: str) -> None:
    before = {r.sha256 for r in stored(stack, corpus_key)}
    again = ingest(stack.url, corpus_key, CORPUS, "--jobs", "4")
    assert again.exit_code == 0, again.summary
    counts = again.summary["counts"]
    assert counts["uploaded"] == 0
    assert counts["failed"] == 0
    assert paths(again.summary["skipped"]) == paths(first_run.summary["uploaded"]) | paths(
        first_run.summary["skipped"]
    )
    # Rejected files are sent again (nothing remembers them locally) and refused again.
    assert paths(again.summary["rejected"]) == paths(first_run.summary["rejected"])
    assert {r.sha256 for r in stored(stack, corpus_key)} == before


@pytest.mark.timeout(INGEST_TIMEOUT_S)
def test_an_ingest_killed_midway_and_run_again_loses_nothing(
    first_run: Run, stack: Stack, new_tenant_key: Callable[[str], str], tmp_path: Path
) -> None:
    key = new_tenant_key("ingest-killed")
    command = [sys.executable, "-m", "cli", "ingest", str(CORPUS), "--jobs", "4"]
    environment = {**os.environ, "C3DSIM_URL": stack.url, "C3DSIM_API_KEY": key}
    process = subprocess.Popen(
        command,
        cwd=REPO,
        env=environment,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + INGEST_TIMEOUT_S / 3
        while len(stored(stack, key)) < KILL_AFTER_STORED:
            assert process.poll() is None, f"the ingest ended ({process.returncode}) too soon"
            assert time.monotonic() < deadline, "the ingest stored too little"
            time.sleep(0.2)
        # Uploads are in flight now (4 jobs): the kill cuts some of them mid-request.
        process.send_signal(signal.SIGKILL)
        assert process.wait(30) == -signal.SIGKILL
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    interrupted = {r.sha256 for r in stored(stack, key)}
    first = first_run.summary
    expected = {e["sha256"] for e in [*first["uploaded"], *first["skipped"]]}
    assert KILL_AFTER_STORED <= len(interrupted) < len(expected)
    assert interrupted <= expected
    # Stored means stored whole: each original reads back with its own hash.
    with C3DSimClient(stack.url, key) as c3dsim:
        for recording in stored(stack, key):
            copy = c3dsim.download_recording(recording.id, tmp_path / f"{recording.id}.c3d")
            assert hashlib.sha256(copy.read_bytes()).hexdigest() == recording.sha256

    resumed = ingest(stack.url, key, CORPUS, "--jobs", "4")
    assert resumed.exit_code == 0, resumed.summary
    summary = resumed.summary
    assert summary["counts"]["failed"] == 0
    # What the killed run stored is skipped, not sent again ...
    assert interrupted <= {e["sha256"] for e in summary["skipped"]}
    assert not interrupted & {e["sha256"] for e in summary["uploaded"]}
    # ... and the end is the uninterrupted run's: the same recordings, each once,
    # and the same files refused.
    recordings = stored(stack, key)
    assert len(recordings) == len({r.sha256 for r in recordings})
    assert {r.sha256 for r in recordings} == expected
    assert paths(summary["rejected"]) == paths(first_run.summary["rejected"])
    # An upload cut off mid-body left no temp file behind on the server.
    deadline = time.monotonic() + 10
    while stack.upload_temp_files() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert stack.upload_temp_files() == []


@pytest.fixture
def archive(tmp_path: Path) -> Path:
    """A small lab archive: two trials, one file twice, one not C3D, one off-pattern."""
    root = tmp_path / "archive"
    (root / "anna" / "2026-12-01").mkdir(parents=True)
    (root / "ben" / "2026-12-02").mkdir(parents=True)
    (root / "loose").mkdir()
    shutil.copy(REFERENCE, root / "anna" / "2026-12-01" / "walk01.c3d")
    shutil.copy(CANDIDATE, root / "ben" / "2026-12-02" / "walk02.C3D")
    shutil.copy(CANDIDATE, root / "ben" / "2026-12-02" / "walk02-copy.c3d")
    (root / "anna" / "2026-12-01" / "notes.c3d").write_text("not a motion capture\n")
    shutil.copy(REFERENCE, root / "loose" / "extra.txt")  # C3D bytes, not a .c3d name
    shutil.copy(THIRD, root / "loose" / "stray.c3d")
    return root


def test_metadata_comes_from_the_path_and_duplicates_are_stored_once(
    archive: Path, stack: Stack, new_tenant_key: Callable[[str], str]
) -> None:
    key = new_tenant_key("ingest-pattern")
    run = ingest(
        stack.url, key, archive,
        "--pattern", "{subject}/{session}/{trial}.c3d", "--tag", "archive-2026", "--jobs", "2",
    )  # fmt: skip
    summary = run.summary
    assert run.exit_code == 0, summary
    assert summary["counts"] == {
        "uploaded": 3, "skipped": 1, "rejected": 1, "failed": 0, "not_done": 0,
    }  # fmt: skip
    (rejected,) = summary["rejected"]
    assert rejected["path"] == "anna/2026-12-01/notes.c3d"
    assert rejected["status"] == 422 and rejected["code"] == "not_c3d" and rejected["reason"]
    (duplicate,) = summary["skipped"]
    assert {duplicate["path"], duplicate["duplicate_of"]} == {
        "ben/2026-12-02/walk02.C3D",
        "ben/2026-12-02/walk02-copy.c3d",
    }
    assert summary["unmatched_pattern"] == ["loose/stray.c3d"]

    by_name = {r.filename: r for r in stored(stack, key)}
    anna = by_name["anna/2026-12-01/walk01.c3d"]
    assert (anna.subject, anna.session, anna.trial) == ("anna", "2026-12-01", "walk01")
    assert anna.tags == ["archive-2026"]
    stray = by_name["loose/stray.c3d"]
    assert (stray.subject, stray.session, stray.trial) == (None, None, None)
    assert stray.tags == ["archive-2026"]
    assert len(by_name) == 3


def test_an_unknown_placeholder_is_refused_before_any_upload(
    archive: Path, stack: Stack, new_tenant_key: Callable[[str], str],
    capsys: pytest.CaptureFixture[str],
) -> None:  # fmt: skip
    key = new_tenant_key("ingest-bad-pattern")
    argv = ["ingest", str(archive), "--url", stack.url, "--key", key]
    assert main([*argv, "--pattern", "{subject}/{date}/{trial}.c3d"]) == 2
    assert "unknown placeholder {date}" in capsys.readouterr().err
    assert stored(stack, key) == []


def test_a_refused_key_ends_the_ingest_before_any_file_is_read(
    archive: Path, stack: Stack, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(["ingest", str(archive), "--url", stack.url, "--key", "c3d_not-a-key"])
    assert code == 1
    err = capsys.readouterr().err
    assert "401" in err and err.count("\n") == 1, err


def test_without_json_the_summary_lists_each_rejection_with_its_reason(
    archive: Path, stack: Stack, new_tenant_key: Callable[[str], str],
    capsys: pytest.CaptureFixture[str],
) -> None:  # fmt: skip
    key = new_tenant_key("ingest-text")
    assert main(["ingest", str(archive), "--url", stack.url, "--key", key]) == 0
    captured = capsys.readouterr()
    assert re.search(r"^  uploaded +3$", captured.out, re.MULTILINE), captured.out
    assert re.search(r"^  skipped +1 \(already stored\)$", captured.out, re.MULTILINE)
    assert "rejected (1)" in captured.out
    assert "anna/2026-12-01/notes.c3d: not_c3d: " in captured.out
    # Not a terminal: one plain line per file on stderr.
    assert len([line for line in captured.err.splitlines() if line.strip()]) == 5


def _sigint_as_a_terminal_delivers_it() -> None:
    """In the child, before exec: SIGINT back to its default action.

    A suite started in the background by a non-interactive shell inherits SIGINT
    ignored (POSIX, for `cmd &`), and Python then installs no KeyboardInterrupt
    handler: the ingest would never see the Ctrl-C this test sends.
    """
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.mark.timeout(INGEST_TIMEOUT_S)
def test_ctrl_c_stops_the_ingest_with_a_summary_and_a_rerun_finishes_it(
    first_run: Run, stack: Stack, new_tenant_key: Callable[[str], str]
) -> None:
    key = new_tenant_key("ingest-ctrl-c")
    command = [sys.executable, "-m", "cli", "ingest", str(CORPUS), "--json", "--quiet"]
    environment = {**os.environ, "C3DSIM_URL": stack.url, "C3DSIM_API_KEY": key}
    process = subprocess.Popen(
        command, cwd=REPO, env=environment, stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        preexec_fn=_sigint_as_a_terminal_delivers_it,
    )  # fmt: skip
    try:
        while len(stored(stack, key)) < KILL_AFTER_STORED // 2:
            assert process.poll() is None, process.communicate()
            time.sleep(0.2)
        process.send_signal(signal.SIGINT)
        out, err = process.communicate(timeout=120)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    assert process.returncode == 130, err
    assert "run the same command again to carry on" in err
    summary = json.loads(out)
    assert summary["interrupted"] is True
    assert summary["counts"]["not_done"] > 0
    # What it reports stored is stored (uploads in flight finished after the summary).
    reported = {e["sha256"] for e in [*summary["uploaded"], *summary["skipped"]]}
    assert reported <= {r.sha256 for r in stored(stack, key)}

    resumed = ingest(stack.url, key, CORPUS)
    assert resumed.exit_code == 0 and resumed.summary["counts"]["failed"] == 0
    first = first_run.summary
    assert {r.sha256 for r in stored(stack, key)} == {
        e["sha256"] for e in [*first["uploaded"], *first["skipped"]]
    }


@pytest.mark.parametrize(
    ("pattern", "path", "metadata"),
    [
        ("{subject}/{session}/{trial}.c3d", "anna/s1/walk01.C3D",
         {"subject": "anna", "session": "s1", "trial": "walk01"}),
        ("{subject}/{session}/{trial}.c3d", "anna/walk01.c3d", None),
        ("{subject}/{session}/{trial}.c3d", "anna/s1/extra/walk01.c3d", None),
        ("**/{subject}/{trial}.c3d", "lab/2026/anna/walk01.c3d",
         {"subject": "anna", "trial": "walk01"}),
        ("**/{subject}/{trial}.c3d", "anna/walk01.c3d", {"subject": "anna", "trial": "walk01"}),
        ("{tag}/{_}/{subject}_{trial}.c3d", "gait/old/anna_03.c3d",
         {"subject": "anna", "trial": "03", "tags": ["gait"]}),
        ("{subject}/*/{subject}-{trial}.c3d", "anna/x/anna-1.c3d",
         {"subject": "anna", "trial": "1"}),
        ("{subject}/*/{subject}-{trial}.c3d", "anna/x/ben-1.c3d", None),
    ],
)  # fmt: skip
def test_a_pattern_maps_a_path_to_metadata(
    pattern: str, path: str, metadata: dict[str, Any] | None
) -> None:
    assert PathPattern.parse(pattern).metadata(path) == metadata


@pytest.mark.parametrize(
    ("pattern", "message"),
    [
        ("{subject}/{date}.c3d", "unknown placeholder {date}"),
        ("{}/x.c3d", "unknown placeholder {}"),
        ("{subject/x.c3d", "unbalanced '{'"),
        ("subject}/x.c3d", "unbalanced '}'"),
        ("  ", "empty"),
    ],
)
def test_an_unusable_pattern_says_why(pattern: str, message: str) -> None:
    with pytest.raises(PatternError, match=re.escape(message)):
        PathPattern.parse(pattern)
