"""The sandbox turns every way a reader can fail into a typed error, in bounded time.

Most tests use ``tests.sandbox_targets:by_name``, a reader that misbehaves as
the file name says ("segfault.c3d" crashes, "sleep.c3d" hangs), so one sandbox
can be shown to crash and then recover. The paths need not exist.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from services.c3d.errors import (
    C3DError,
    ReaderCrashed,
    ReaderOutOfMemory,
    ReaderTimeout,
    UnknownUnits,
    UnreadableC3D,
)
from services.c3d.sandbox import ReaderSandbox, default_sandbox, read_c3d
from tests import sandbox_targets

BY_NAME = "tests.sandbox_targets:by_name"
HANGS_EZC3D = "btkdata/Input/C3DSamples/c3d.org/sample18/bad_parameter_section.c3d"
SLACK_S = 2.0  # killing and reaping a child, on a loaded CI machine


@pytest.fixture
def sandbox() -> Iterator[ReaderSandbox]:
    with ReaderSandbox(timeout_s=20, memory_bytes=2 * 2**30, cpu_s=20, target=BY_NAME) as box:
        yield box


def _warnings(box: ReaderSandbox, name: str) -> dict[str, str]:
    pairs = (w.split("=", 1) for w in box.read(name).warnings)
    return dict(pairs)


@pytest.mark.timeout(60)
def test_segfault_in_the_reader_is_reader_crashed_and_the_next_read_works(
    sandbox: ReaderSandbox,
) -> None:
    with pytest.raises(ReaderCrashed, match=r"crashed on this file \(SIGSEGV\)"):
        sandbox.read("segfault.c3d")
    assert sandbox.read("fine.c3d").warnings == (os.path.abspath("fine.c3d"),)


@pytest.mark.timeout(60)
def test_abort_in_the_reader_is_reader_crashed(sandbox: ReaderSandbox) -> None:
    with pytest.raises(ReaderCrashed, match=r"\(SIGABRT\)"):
        sandbox.read("abort.c3d")
    sandbox.read("fine.c3d")


@pytest.mark.timeout(60)
def test_reader_exiting_on_its_own_is_reader_crashed(sandbox: ReaderSandbox) -> None:
    with pytest.raises(ReaderCrashed, match="exit code 3"):
        sandbox.read("exit.c3d")
    sandbox.read("fine.c3d")


@pytest.mark.timeout(60)
def test_hanging_reader_times_out_within_the_limit_and_the_next_read_works() -> None:
    with ReaderSandbox(timeout_s=1.0, target=BY_NAME) as box:
        box.read("warm-up.c3d")  # the first read also starts the child
        started = time.monotonic()
        with pytest.raises(ReaderTimeout, match=r"did not finish within 1 s"):
            box.read("sleep.c3d")
        assert time.monotonic() - started < 1.0 + SLACK_S
        box.read("fine.c3d")


@pytest.mark.timeout(60)
def test_a_timeout_is_retried_once_with_the_on_timeout_target_within_the_same_budget() -> None:
    small = "tests.sandbox_targets:small_recording"
    with ReaderSandbox(timeout_s=1.0, target=BY_NAME, on_timeout=small) as box:
        recording = box.read("sleep.c3d")
        # The primary reader gets the budget less the retry's share (half).
        assert recording.warnings == (
            "the primary reader did not finish within 0.5 s",
            os.path.abspath("sleep.c3d"),
        )
    # When the retry fails too, the caller sees a timeout, and both readers
    # together took no more than the one budget.
    with ReaderSandbox(timeout_s=1.0, target=BY_NAME, on_timeout=BY_NAME) as box:
        box.read("warm-up.c3d")
        started = time.monotonic()
        with pytest.raises(ReaderTimeout, match="within the 1 s allowed for this file"):
            box.read("sleep.c3d")
        # The retry's child starts on first use (not counted in the budget).
        assert time.monotonic() - started < 1.0 + 2 * SLACK_S


@pytest.mark.timeout(60)
def test_busy_reader_is_stopped_by_the_cpu_limit() -> None:
    with ReaderSandbox(timeout_s=30, cpu_s=1, target=BY_NAME) as box:
        started = time.monotonic()
        with pytest.raises(ReaderTimeout, match="CPU time limit of 1 s"):
            box.read("spin.c3d")
        # RLIMIT_CPU counts whole seconds, so the budget is 1 to 2 s.
        assert time.monotonic() - started < 2.0 + SLACK_S
        box.read("fine.c3d")


@pytest.mark.timeout(60)
def test_reader_allocating_too_much_is_out_of_memory_and_the_next_read_works() -> None:
    with ReaderSandbox(memory_bytes=2**30, target=BY_NAME) as box:
        with pytest.raises((ReaderOutOfMemory, ReaderCrashed)) as raised:
            box.read("allocate.c3d")
        if isinstance(raised.value, ReaderOutOfMemory):
            assert "1 GiB" in str(raised.value)
        box.read("fine.c3d")


@pytest.mark.timeout(60)
def test_typed_error_in_the_child_arrives_with_its_type_and_message(
    sandbox: ReaderSandbox,
) -> None:
    with pytest.raises(UnknownUnits) as raised:
        sandbox.read("typed.c3d")
    assert str(raised.value) == "POINT:UNITS is 'furlong', which cannot be converted to millimetres"
    assert raised.value.code == "unknown_units"


@pytest.mark.timeout(60)
def test_plain_exception_arrives_as_unreadable_with_the_traceback_only_in_the_log(
    sandbox: ReaderSandbox, caplog: pytest.LogCaptureFixture
) -> None:
    with (
        caplog.at_level(logging.WARNING, logger="services.c3d.sandbox"),
        pytest.raises(UnreadableC3D) as raised,
    ):
        sandbox.read("value_error.c3d")
    message = str(raised.value)
    assert message == (
        "the C3D reader rejected this file: the third parameter block is inconsistent second line"
    )
    assert "Traceback" not in message
    (record,) = [r for r in caplog.records if getattr(r, "error_type", None) == "ValueError"]
    assert record.c3d_path == os.path.abspath("value_error.c3d")  # type: ignore[attr-defined]
    assert "Traceback" in record.child_traceback  # type: ignore[attr-defined]
    assert "raise_value_error" in record.child_traceback  # type: ignore[attr-defined]


@pytest.mark.timeout(60)
def test_result_that_is_not_a_recording_is_refused(sandbox: ReaderSandbox) -> None:
    with pytest.raises(UnreadableC3D, match="forbidden object"):
        sandbox.read("forbidden.c3d")
    sandbox.read("fine.c3d")


@pytest.mark.timeout(60)
def test_large_arrays_come_back_equal_and_writable(sandbox: ReaderSandbox) -> None:
    recording = sandbox.read("large.c3d")
    expected = sandbox_targets.large_recording("large.c3d").positions_mm
    np.testing.assert_array_equal(recording.positions_mm, expected)
    assert recording.positions_mm.flags.writeable
    recording.positions_mm[0, 0, 0] = 1.0  # a private copy-on-write mapping


@pytest.mark.timeout(60)
def test_child_is_reused_then_recycled_after_max_tasks() -> None:
    with ReaderSandbox(max_tasks_per_child=2, target=BY_NAME) as box:
        pids = [_warnings(box, "limits.c3d")["pid"] for _ in range(3)]
    assert pids[0] == pids[1] != pids[2]


@pytest.mark.timeout(60)
def test_child_has_its_limits_set_and_ignores_ctrl_c(sandbox: ReaderSandbox) -> None:
    limits = _warnings(sandbox, "limits.c3d")
    assert int(limits["as"]) == 2 * 2**30
    assert int(limits["core"]) == 0
    assert 20 <= int(limits["cpu"]) <= 25
    assert limits["sigint"] == str(int(signal.SIG_IGN))


@pytest.mark.timeout(60)
def test_child_inherits_no_socket_or_file_of_the_parent(
    sandbox: ReaderSandbox, tmp_path: Path
) -> None:
    listener = socket.create_server(("127.0.0.1", 0))
    open_file = (tmp_path / "open-in-parent.txt").open("w")
    try:
        seen = sandbox.read("descriptors.c3d").warnings
    finally:
        inode = os.fstat(listener.fileno()).st_ino
        listener.close()
        open_file.close()
    assert not any(f"socket:[{inode}]" in line for line in seen)
    assert not any("open-in-parent" in line for line in seen)


@pytest.mark.timeout(60)
def test_concurrent_reads_from_threads_each_get_their_own_result(
    sandbox: ReaderSandbox,
) -> None:
    results: dict[str, tuple[str, ...]] = {}

    def read(name: str) -> None:
        results[name] = sandbox.read(name).warnings

    names = [f"file{i}.c3d" for i in range(24)]
    threads = [threading.Thread(target=read, args=(name,)) for name in names]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert results == {name: (os.path.abspath(name),) for name in names}


@pytest.mark.timeout(60)
def test_relative_paths_are_resolved_in_the_callers_directory(
    sandbox: ReaderSandbox, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    assert sandbox.read("here.c3d").warnings == (str(tmp_path / "here.c3d"),)


@pytest.mark.timeout(60)
def test_closed_sandbox_refuses_to_read() -> None:
    box = ReaderSandbox(target=BY_NAME)
    box.read("fine.c3d")
    box.close()
    with pytest.raises(RuntimeError, match="closed"):
        box.read("fine.c3d")


@pytest.mark.timeout(60)
def test_missing_reader_module_is_a_deployment_error_not_a_file_error() -> None:
    with (
        ReaderSandbox(target="tests.no_such_module:read") as box,
        pytest.raises(RuntimeError, match="ModuleNotFoundError"),
    ):
        box.read("fine.c3d")


def test_target_must_be_importable_by_name() -> None:
    with pytest.raises(ValueError, match="top-level"):
        ReaderSandbox(target=lambda path: sandbox_targets.small_recording(path))
    assert ReaderSandbox(target=sandbox_targets.by_name).target == BY_NAME


@pytest.mark.timeout(60)
def test_read_c3d_uses_the_sandbox_it_is_given(sandbox: ReaderSandbox) -> None:
    assert read_c3d("given.c3d", sandbox=sandbox).warnings == (os.path.abspath("given.c3d"),)
    assert default_sandbox() is default_sandbox()


@pytest.mark.timeout(60)
def test_corpus_file_that_hangs_ezc3d_gives_a_typed_error_in_bounded_time(corpus: Path) -> None:
    # Unbounded, ezc3d grows by ~1 GB/s on this file; the address-space limit
    # stops it at its first huge allocation.
    with ReaderSandbox(timeout_s=10) as box:
        started = time.monotonic()
        with pytest.raises(C3DError):
            box.read(corpus / HANGS_EZC3D)
        assert time.monotonic() - started < 10 + SLACK_S


@pytest.mark.timeout(60)
def test_ezc3d_running_out_of_address_space_is_out_of_memory(corpus: Path) -> None:
    with (
        ReaderSandbox(target="tests.sandbox_targets:ezc3d_recording") as box,
        pytest.raises(ReaderOutOfMemory),
    ):
        box.read(corpus / HANGS_EZC3D)


@pytest.mark.timeout(60)
def test_corpus_file_that_hangs_ezc3d_times_out_when_memory_allows(corpus: Path) -> None:
    with ReaderSandbox(timeout_s=1.5, memory_bytes=12 * 2**30) as box:
        started = time.monotonic()
        with pytest.raises(ReaderTimeout):
            box.read(corpus / HANGS_EZC3D)
        assert time.monotonic() - started < 1.5 + SLACK_S


@pytest.mark.timeout(60)
def test_child_killed_while_idle_is_replaced_without_blaming_the_next_file(
    sandbox: ReaderSandbox,
) -> None:
    pid = int(_warnings(sandbox, "limits.c3d")["pid"])
    os.kill(pid, signal.SIGKILL)
    deadline = time.monotonic() + 10
    while os.path.exists(f"/proc/{pid}") and time.monotonic() < deadline:
        time.sleep(0.01)  # until the fork server has reaped it
    time.sleep(0.1)
    assert int(_warnings(sandbox, "limits.c3d")["pid"]) != pid


class _Interrupted(Exception):
    pass


def _interrupt(signum: int, frame: object) -> None:
    raise _Interrupted


@pytest.mark.timeout(60, method="thread")  # the test needs SIGALRM itself
def test_read_interrupted_while_waiting_does_not_answer_the_next_read_with_a_stale_reply(
    sandbox: ReaderSandbox,
) -> None:
    sandbox.read("warm-up.c3d")
    previous = signal.signal(signal.SIGALRM, _interrupt)
    try:
        signal.setitimer(signal.ITIMER_REAL, 0.3)
        with pytest.raises(_Interrupted):
            sandbox.read("slow.c3d")  # answers after 1 s
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
    time.sleep(1.0)
    assert sandbox.read("fine.c3d").warnings == (os.path.abspath("fine.c3d"),)
