"""Run-folder guards under real faults: a real `python -m mislab run` process killed by its pid.

A small rendering config (staircase-1, 32x24, reference cached in the session's temporary cache)
is run as a separate process and killed once its staging folder holds its first files. Then:
the target holds exactly what it held before (the old run byte for byte, or nothing), never a
mix; `mislab report` refuses what the kill left; a rerun into the same --out completes and
cleans up. Before the staging design, a killed or failing rerun left the new config.resolved.yaml
and run_info.json beside the old metrics.json, and `mislab report` accepted the folder.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from mislab.cli import main
from mislab.runs import is_complete, read_marker

from test_run_folders import leftovers, snapshot

ROOT = Path(__file__).resolve().parents[1]
TECHNIQUES = [{"type": "light", "selection": "uniform", "point": "spherical"}, {"type": "bsdf"}]
CONFIG = {
    "name": "killed",
    "scene": {"type": "staircase-1", "width": 32, "height": 24},
    "reference": {"light_samples": 4, "batches": 2},
    "seed": 1,
    "budget": {"samples_per_technique": 8, "ladder": [2, 8], "equal_time": False},
    "methods": [{"label": "balance", "techniques": TECHNIQUES, "weighting": {"method": "balance"}},
                {"label": "Direct", "techniques": TECHNIQUES, "weighting": {"method": "direct"}}],
}


@pytest.fixture(scope="module")
def good_run(tmp_path_factory):
    """A complete run made in-process (also caches the reference for the killed processes)."""
    folder = tmp_path_factory.mktemp("faults")
    config = folder / "config.yaml"
    config.write_text(yaml.safe_dump(CONFIG))
    good = folder / "good"
    assert main(["run", str(config), "--out", str(good)]) == 0
    return config, good


@pytest.fixture()
def copy_of_good(good_run, tmp_path):
    config, good = good_run
    out = tmp_path / "run"
    shutil.copytree(good, out)
    return config, out


def _start(config: Path, out: Path, *flags: str) -> tuple[subprocess.Popen, Path]:
    log = out.parent / f"{out.name}.stderr"
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    process = subprocess.Popen([sys.executable, "-m", "mislab", "run", str(config), "--out", str(out), *flags],
                               cwd=out.parent, env=env, stdout=subprocess.DEVNULL, stderr=open(log, "w"))
    return process, log


def _staging_once_started(process: subprocess.Popen, out: Path, log: Path, timeout: float = 120) -> Path:
    """Wait until the process's staging folder holds run_info.json (the run is under way)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for staging in out.parent.glob(f".{out.name}.staging.*.{process.pid}.*"):
            if (staging / "run_info.json").is_file():
                return staging
        if process.poll() is not None:
            pytest.fail(f"the run ended before it could be killed: {log.read_text()[-2000:]}")
        time.sleep(0.005)
    process.kill()
    pytest.fail("the run did not start within the timeout")


def _report_refuses(folder: Path, reason: str, tmp_path: Path, capsys) -> None:
    capsys.readouterr()
    assert main(["report", str(folder), "--out", str(tmp_path / "report")]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err and reason in err, err
    assert not (tmp_path / "report").exists()


def test_sigkill_mid_rerun_keeps_the_old_run_then_rerun_completes(copy_of_good, tmp_path, capsys):
    config, out = copy_of_good
    before, old = snapshot(out), read_marker(out)
    process, log = _start(config, out, "--overwrite", "--set", "seed=2")
    staging = _staging_once_started(process, out, log)
    os.kill(process.pid, signal.SIGKILL)
    assert process.wait(timeout=60) == -signal.SIGKILL
    assert snapshot(out) == before and read_marker(out)["run_id"] == old["run_id"]      # untouched, complete
    assert staging.is_dir() and not is_complete(staging)                               # SIGKILL leaves it ...
    _report_refuses(staging, "staging folder of an unfinished", tmp_path, capsys)      # ... never taken for a run
    assert main(["run", str(config), "--out", str(out), "--overwrite", "--set", "seed=2"]) == 0
    assert not staging.exists() and leftovers(out) == ["run.stderr"]                   # the rerun cleaned it up
    marker = read_marker(out)
    assert marker["run_id"] != old["run_id"] and set(marker["files"]) == set(snapshot(out)) - {"run.complete.json"}
    assert yaml.safe_load((out / "config.resolved.yaml").read_text())["seed"] == 2      # one run, all of it
    assert json.loads((out / "metrics.json").read_text())["seed"] == 2
    assert json.loads((out / "run_info.json").read_text())["run_id"] == marker["run_id"]


def test_sigint_mid_run_leaves_nothing(good_run, tmp_path, capsys):
    config, _ = good_run
    out = tmp_path / "fresh"
    process, log = _start(config, out)
    _staging_once_started(process, out, log)
    os.kill(process.pid, signal.SIGINT)
    assert process.wait(timeout=60) == 130
    err = log.read_text()
    assert "Traceback" not in err and "interrupted" in err.strip().splitlines()[-1]
    assert not out.exists() and leftovers(out) == ["fresh.stderr"]
    _report_refuses(out, "no such folder", tmp_path, capsys)


def test_sigterm_mid_rerun_keeps_the_old_run(copy_of_good, tmp_path):
    config, out = copy_of_good
    before = snapshot(out)
    process, log = _start(config, out, "--overwrite", "--set", "seed=3")
    _staging_once_started(process, out, log)
    os.kill(process.pid, signal.SIGTERM)
    assert process.wait(timeout=60) == 128 + signal.SIGTERM
    assert "Traceback" not in log.read_text()
    assert snapshot(out) == before and leftovers(out) == ["run.stderr"]


@pytest.mark.parametrize("overrides", [
    ["scene.camera.position=[0, 1, -50]", "scene.camera.look_at=[0, 1, -100]"],   # sees no shading point
    ["scene.width=0"],
], ids=["camera-sees-nothing", "width-0"])
def test_rerun_with_a_config_error_leaves_the_good_run(copy_of_good, overrides, capsys):
    """Before: a camera that sees nothing failed late (ZeroDivisionError) after writing the new
    config.resolved.yaml and run_info.json over the good run's; the folder still looked complete."""
    config, out = copy_of_good
    before = snapshot(out)
    argv = ["run", str(config), "--out", str(out), "--overwrite"] + [f"--set={o}" for o in overrides]
    try:
        code = main(argv)
    except Exception:   # noqa: BLE001 -- a late error may still be a traceback (issue 8, another fix)
        code = None
    assert code != 0
    assert snapshot(out) == before and leftovers(out) == []
