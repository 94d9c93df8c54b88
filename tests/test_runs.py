"""mislab.runs: staged, all-or-nothing run folders (refuse / overwrite / resume, cleanup, permissions)."""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from mislab import runs
from mislab.outputs import atomic_write
from mislab.runs import MARKER, RunFolderError, is_complete, read_marker, staged_run


def _write_run(out: Path, value: str, **options) -> runs.StagedRun:
    with staged_run(out, "test", {"value": value}, **options) as run:
        if not run.kept:
            (run.path / "data.txt").write_text(value)
            (run.path / "sub").mkdir()
            atomic_write(run.path / "sub" / "metrics.json", lambda t: t.write_text(json.dumps({"value": value})))
    return run


def _siblings(out: Path) -> list[str]:
    """Everything next to ``out`` other than ``out`` itself (staging folders, temporary files)."""
    return sorted(p.name for p in out.parent.iterdir() if p.name != out.name)


def test_fresh_run_is_complete_with_marker_written_last(tmp_path):
    out = tmp_path / "run"
    run = _write_run(out, "a")
    assert is_complete(out) and not run.kept
    marker = read_marker(out)
    assert marker["kind"] == "test" and marker["run_id"] == run.run_id
    assert marker["config_sha256"] == runs.config_sha256({"value": "a"})
    assert marker["files"] == ["data.txt", "sub/metrics.json"]          # the marker itself is written after
    assert (out / "data.txt").read_text() == "a" and _siblings(out) == []


def test_empty_existing_folder_is_used(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    _write_run(out, "a")
    assert is_complete(out)


def test_non_empty_target_refused_unless_overwrite_or_resume(tmp_path):
    out = tmp_path / "run"
    first = _write_run(out, "a")
    with pytest.raises(RunFolderError, match=r"holds a complete test run .*--overwrite.*--resume") as error:
        _write_run(out, "b")
    assert "\n" not in str(error.value) and str(out) in str(error.value)
    assert (out / "data.txt").read_text() == "a"
    kept = _write_run(out, "a", resume=True)                             # same config: kept, nothing written
    assert kept.kept and kept.run_id == first.run_id and read_marker(out)["run_id"] == first.run_id
    with pytest.raises(RunFolderError, match="another config"):          # resume never keeps another config
        _write_run(out, "b", resume=True)
    replaced = _write_run(out, "b", overwrite=True)
    assert read_marker(out)["run_id"] == replaced.run_id != first.run_id
    assert (out / "data.txt").read_text() == "b" and _siblings(out) == []


def test_incomplete_run_refused_then_redone_by_resume(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "metrics.json").write_text("{}")                             # e.g. a run from before markers
    (out / "images").mkdir()
    with pytest.raises(RunFolderError, match="incomplete run"):
        _write_run(out, "a")
    run = _write_run(out, "a", resume=True)
    assert not run.kept and is_complete(out) and not (out / "images").exists()


def test_folder_with_other_files_never_replaced(tmp_path):
    out = tmp_path / "home"
    out.mkdir()
    (out / "thesis.tex").write_text("precious")
    (out / "config.yaml").write_text("x: 1")
    for options in ({}, {"overwrite": True}, {"resume": True}):
        with pytest.raises(RunFolderError, match="not a mislab run"):
            _write_run(out, "a", **options)
    assert (out / "thesis.tex").read_text() == "precious" and _siblings(out) == []


def test_out_is_a_file(tmp_path):
    out = tmp_path / "file"
    out.write_text("x")
    for options in ({}, {"overwrite": True}):
        with pytest.raises(RunFolderError, match="is an existing file"):
            _write_run(out, "a", **options)
    assert out.read_text() == "x" and _siblings(out) == []


@pytest.mark.parametrize("failure", [RuntimeError, KeyboardInterrupt, SystemExit])
def test_exception_leaves_old_run_and_no_staging(tmp_path, failure):
    out = tmp_path / "run"
    first = _write_run(out, "a")
    with pytest.raises(failure):
        with staged_run(out, "test", {"value": "b"}, overwrite=True) as run:
            (run.path / "data.txt").write_text("b")
            atomic_write(run.path / "half.json", lambda t: t.write_text("{"))
            raise failure()
    assert read_marker(out)["run_id"] == first.run_id and (out / "data.txt").read_text() == "a"
    assert sorted(p.name for p in out.rglob("*")) == sorted([MARKER, "data.txt", "sub", "metrics.json"])
    assert _siblings(out) == []


def test_stale_staging_of_a_dead_process_is_removed_live_and_foreign_kept(tmp_path):
    out = tmp_path / "run"
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        host = runs._host()
        stale = tmp_path / f".run.staging.{host}.{dead.pid}.0a1b"
        live = tmp_path / f".run.staging.{host}.{sleeper.pid}.0a1c"
        foreign = tmp_path / f".run.staging.otherhost.{dead.pid}.0a1d"
        for folder in (stale, live, foreign):
            folder.mkdir()
            (folder / MARKER).write_text(json.dumps({"kind": "test"}))    # killed right before the rename
            assert runs.is_staging_folder(folder) and not is_complete(folder)
        _write_run(out, "a")
        assert not stale.exists() and live.exists() and foreign.exists()
    finally:
        sleeper.kill()
        sleeper.wait()


def test_concurrent_writers_one_wins_complete(tmp_path):
    """Four threads write the same fresh target at once without overwrite: exactly one commits
    (its own files under its own marker), the others get a one-line error; nothing is left over."""
    out = tmp_path / "run"
    barrier = threading.Barrier(4)
    outcomes: dict[str, object] = {}

    def writer(value: str) -> None:
        try:
            with staged_run(out, "test", {"value": value}) as run:
                (run.path / "data.txt").write_text(value)
                barrier.wait(timeout=10)
            outcomes[value] = run.run_id
        except RunFolderError as error:
            outcomes[value] = error

    threads = [threading.Thread(target=writer, args=(str(i),)) for i in range(4)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    winners = [value for value, outcome in outcomes.items() if isinstance(outcome, str)]
    assert len(winners) == 1 and len(outcomes) == 4
    assert all("another process" in str(outcomes[v]) for v in outcomes if v not in winners)
    marker = read_marker(out)
    assert marker["run_id"] == outcomes[winners[0]] and (out / "data.txt").read_text() == winners[0]
    assert _siblings(out) == []


@pytest.mark.parametrize("umask, file_mode, folder_mode", [(0o022, 0o644, 0o755), (0o027, 0o640, 0o750)])
def test_outputs_have_the_umask_permissions(tmp_path, umask, file_mode, folder_mode):
    """atomic_write used mkstemp (0600 whatever the umask); files and folders now follow the umask."""
    previous = os.umask(umask)
    try:
        out = tmp_path / "run"
        _write_run(out, "a")
        plain = atomic_write(tmp_path / "plain.json", lambda t: t.write_text("{}"))
    finally:
        os.umask(previous)
    for path in (plain, out / "sub" / "metrics.json", out / MARKER, out / "data.txt"):
        assert stat.S_IMODE(path.stat().st_mode) == file_mode, path
    for path in (out, out / "sub"):
        assert stat.S_IMODE(path.stat().st_mode) == folder_mode, path


def test_atomic_write_leaves_no_temporary_on_failure(tmp_path):
    def failing(temporary: Path) -> None:
        temporary.write_text("half")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        atomic_write(tmp_path / "x.json", failing)
    assert list(tmp_path.iterdir()) == []


def test_symlinked_target_stays_a_symlink(tmp_path):
    real = tmp_path / "real"
    _write_run(real, "a")
    link = tmp_path / "link"
    link.symlink_to(real)
    _write_run(link, "b", overwrite=True)
    assert link.is_symlink() and (real / "data.txt").read_text() == "b" and is_complete(link)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link", "real"]


def test_parent_is_a_file(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(RunFolderError, match="a file is in the way"):
        _write_run(tmp_path / "file" / "run", "a")
