"""Sweeps (mislab.sweep): plans, run folders, resume, the local and Dask engines, faults.

The Dask tests use a real LocalCluster of 2 worker processes (no mock); one is killed by its pid
mid-sweep."""

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from mislab.config import ConfigError
from mislab.runs import MARKER, is_complete, is_staging_folder
from mislab.sweep import SWEEP_FILE, plan_sweep, read_sweep, run_sweep
from mislab.sweep.plan import run_name, split_values

ROOT = Path(__file__).resolve().parents[1]

TINY = """\
name: tiny
problem:
  domain: [0.0, 1.0]
  integrand:
    terms:
      - {type: gaussian, loc: 0.5, scale: 0.06}
  techniques:
    - {name: p1, type: truncated_normal, loc: 0.25, scale: 0.11, low: 0.0, high: 1.0}
    - {name: p2, type: truncated_normal, loc: 0.5, scale: 0.3, low: 0.0, high: 1.0}
  counts: [1, 1]
methods:
  - {method: balance}
  - {method: power, beta: 2, label: power}
  - {method: direct}
iterations: [1, 4, 16]
replicas: 100
seed: 0
charts: false
"""

TIMING_KEYS = {"seconds", "sampling_seconds", "time_s", "wall_time_s", "cpu_time_s", "total_s", "setup_s",
               "started_utc", "completed_utc"}


def _without_timings(value):
    if isinstance(value, dict):
        return {key: _without_timings(item) for key, item in value.items() if key not in TIMING_KEYS}
    if isinstance(value, list):
        return [_without_timings(item) for item in value]
    return value


def _metrics(folder: Path) -> dict:
    return _without_timings(json.loads((folder / "metrics.json").read_text()))


@pytest.fixture
def tiny(tmp_path) -> Path:
    path = tmp_path / "tiny.yaml"
    path.write_text(TINY)
    return path


def test_plan_grid_times_zip_with_readable_names_and_checked_keys(tiny):
    plan, _ = plan_sweep(tiny, ["replicas=50"], ["seed=1,2", "methods.'power'.beta=2,3"], ["iterations=[1],[1, 4]"])
    assert len(plan.runs) == 2 * 2 * 2                         # grid 2 x 2, times the 2 zipped rows ...
    plan, _ = plan_sweep(tiny, [], ["seed=1,2,3"], ["methods.'power'.beta=2,3", "replicas=40,60"])
    assert len(plan.runs) == 3 * 2                                # ... grid x zipped rows
    first = plan.runs[0]
    assert first.overrides == ("seed=1", "methods.'power'.beta=2", "replicas=40")
    assert first.name.startswith("seed-1_power.beta-2_replicas-40-") and len(first.name.rsplit("-", 1)[1]) == 8
    assert plan.run_config(first)["methods"][1] == {"method": "power", "beta": 2, "label": "power"}
    assert len({run.name for run in plan.runs}) == 6
    assert split_values("1,[2, 3],{a: 1, b: 2},'x,y'") == ["1", "[2, 3]", "{a: 1, b: 2}", "'x,y'"]
    assert run_name([("seed", "1")]) != run_name([("seed", "01")])
    # the same command gives the same sweep id (what makes a rerun resume); another grid another id
    assert plan_sweep(tiny, [], ["seed=1,2,3"], ["methods.'power'.beta=2,3", "replicas=40,60"])[0].sweep_id == plan.sweep_id
    assert plan_sweep(tiny, [], ["seed=1,2"])[0].sweep_id != plan.sweep_id
    with pytest.raises(ConfigError, match="same number of values"):
        plan_sweep(tiny, [], [], ["seed=1,2", "replicas=3"])
    with pytest.raises(ConfigError, match="no entry has the label 'nope'"):
        plan_sweep(tiny, [], ["methods.'nope'.beta=1,2"])
    with pytest.raises(ConfigError, match="empty value"):
        plan_sweep(tiny, [], ["seed=1,,2"])


def test_sweep_block_in_yaml_and_config_errors_before_any_work(tiny, tmp_path):
    tiny.write_text(TINY + "sweep:\n  grid: {seed: [1, 2]}\n  zip: {replicas: [20, 30]}\n")
    plan, block = plan_sweep(tiny, [], ["seed=5,6,7"])           # the command line replaces the block's key
    assert [run.overrides for run in plan.runs][:2] == [("seed=5", "replicas=20"), ("seed=5", "replicas=30")]
    assert "sweep" not in plan.base and len(plan.runs) == 6
    tiny.write_text(TINY + "sweep:\n  grid: {seed: []}\n")
    with pytest.raises(ConfigError, match=r"key 'sweep.grid.seed': needs at least one value"):
        plan_sweep(tiny)
    tiny.write_text(TINY)
    out = tmp_path / "bad"
    with pytest.raises(ConfigError, match=r"sweep run replicas-0-\w+ \(replicas=0\): .*key 'replicas'"):
        run_sweep(tiny, out, grid=["replicas=10,0"], workers=1)
    assert not out.exists()                                       # nothing written


def test_local_sweep_resumes_and_redoes_only_unfinished_runs(tiny, tmp_path):
    out = tmp_path / "sweep"
    first = run_sweep(tiny, out, ["replicas=50"], ["seed=1,2", "methods.'power'.beta=2,3"], workers=2)
    assert first.count("done") == 4 and first.count("failed") == 0
    names = sorted(run["name"] for run in read_sweep(out)["runs"])
    assert sorted(path.name for path in out.iterdir() if path.is_dir()) == names
    info = json.loads((out / names[0] / "run_info.json").read_text())
    assert info["sweep_id"] == first.sweep_id and info["sweep_run"] == names[0]
    assert info["overrides"][0] == "replicas=50" and len(info["overrides"]) == 3 and "git_dirty" in info
    before = {name: _metrics(out / name) for name in names}
    # an interrupted run: its marker missing (half-written), and a dead process's staging folder beside it
    (out / names[1] / MARKER).unlink()
    stale = out / f".{names[2]}.staging.{os.uname().nodename}.999999999.deadbeef"
    stale.mkdir()
    (stale / "metrics.json").write_text("{")
    again = run_sweep(tiny, out, ["replicas=50"], ["seed=1,2", "methods.'power'.beta=2,3"], workers=2)
    statuses = {result["name"]: result["status"] for result in again.results}
    assert statuses == {name: ("done" if name == names[1] else "kept") for name in names}
    assert not stale.exists() and all(is_complete(out / name) for name in names)
    assert {name: _metrics(out / name) for name in names} == before      # the redone run: identical numbers


def test_interrupted_local_sweep_resumes(tiny, tmp_path):
    """A real SIGINT to `mislab sweep` mid-sweep: exit 130, no run half-written; the rerun finishes it."""
    out = tmp_path / "sweep"
    tiny.write_text(TINY.replace("replicas: 100", "replicas: 4000").replace("[1, 4, 16]", "[1, 4, 16, 64]"))
    command = [sys.executable, "-m", "mislab", "sweep", str(tiny), "--grid", "seed=1,2,3,4,5,6", "--out", str(out),
               "--workers", "1"]
    environment = dict(os.environ, PYTHONPATH=str(ROOT))
    process = subprocess.Popen(command, cwd=ROOT, env=environment, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True, start_new_session=True)
    deadline = time.time() + 120
    while time.time() < deadline and not any(is_complete(path) for path in out.glob("seed-*")):
        time.sleep(0.05)
    os.killpg(process.pid, signal.SIGINT)            # like Ctrl-C: the whole process group
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == 130, stderr
    assert "rerun the same command to resume" in stderr
    folders = [path for path in out.iterdir() if path.is_dir()]
    assert not any(is_staging_folder(path) for path in folders)
    finished = [path for path in folders if is_complete(path)]
    assert 1 <= len(finished) < 6 and len(finished) == len(folders)
    rerun = subprocess.run(command, cwd=ROOT, env=environment, capture_output=True, text=True, timeout=300)
    assert rerun.returncode == 0, rerun.stderr
    assert f"{len(finished)} kept" in rerun.stdout and f"{6 - len(finished)} done" in rerun.stdout
    assert sum(is_complete(path) for path in out.iterdir()) == 6


def test_sweep_out_that_is_not_a_sweep_folder_is_refused(tiny, tmp_path):
    from mislab.runs import RunFolderError

    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    with pytest.raises(RunFolderError, match="holds no sweep.json"):
        run_sweep(tiny, other, grid=["seed=1,2"], workers=1)
    assert sorted(path.name for path in other.iterdir()) == ["notes.txt"]


def test_dask_and_local_engines_give_identical_metrics(tiny, tmp_path, dask_client):
    assert all(address.startswith("tcp://127.0.0.1:") for address in dask_client.scheduler_info()["workers"])
    assert dask_client.scheduler.address.startswith("tcp://127.0.0.1:")      # localhost only
    grid = ["seed=1,2", "methods.'power'.beta=2,3"]
    local = run_sweep(tiny, tmp_path / "local", grid=grid, workers=2)
    dask = run_sweep(tiny, tmp_path / "dask", grid=grid, engine="dask", client=dask_client)
    assert local.sweep_id == dask.sweep_id and dask.count("done") == 4
    for result in local.results:
        assert _metrics(tmp_path / "local" / result["name"]) == _metrics(tmp_path / "dask" / result["name"])


def test_dask_worker_killed_mid_sweep_has_its_runs_redone_elsewhere(tiny, tmp_path, dask_client):
    """Kill (SIGKILL) the worker process that is writing a run: the scheduler reschedules its task on
    the other worker; every run is present once, complete, and nothing half-written is left or reported."""
    tiny.write_text(TINY.replace("replicas: 100", "replicas: 4000").replace("[1, 4, 16]", "[1, 4, 16, 64]"))
    out = tmp_path / "sweep"
    pids = set(dask_client.run(os.getpid).values())
    killed = []

    def kill_a_busy_worker():
        deadline = time.time() + 120
        while time.time() < deadline and not killed:
            for path in out.glob(".*.staging.*") if out.exists() else ():
                pid = int(path.name.split(".staging.", 1)[1].split(".")[1])
                if pid in pids:
                    os.kill(pid, signal.SIGKILL)
                    killed.append((pid, path.name))
                    return
            time.sleep(0.02)

    killer = threading.Thread(target=kill_a_busy_worker)
    killer.start()
    outcome = run_sweep(tiny, out, grid=["seed=1,2,3,4,5,6"], engine="dask", client=dask_client)
    killer.join()
    assert killed, "no run was seen in progress"
    names = [run["name"] for run in read_sweep(out)["runs"]]
    assert sorted(result["name"] for result in outcome.results) == sorted(names)     # each run reported once
    assert outcome.count("done") == 6, outcome.results
    folders = sorted(path.name for path in out.iterdir() if path.is_dir())
    assert folders == sorted(names) and all(is_complete(out / name) for name in names)   # no staging left
    killed_run = killed[0][1][1:].split(".staging.")[0]
    assert json.loads((out / killed_run / "run_info.json").read_text())["sweep_run"] == killed_run
    assert killed[0][0] not in {result["pid"] for result in outcome.results}


def _sweep_cli(arguments: list[str], timeout: float = 300) -> subprocess.CompletedProcess:
    environment = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "mislab", *arguments], cwd=ROOT, env=environment,
                          capture_output=True, text=True, timeout=timeout)


def test_design_configs_sweep_end_to_end_without_progress_bars_and_report(tmp_path):
    """A scene design (2 seeds, tiny training, several pixel blocks in training and rendering) and the
    1-D design config swept by `mislab sweep` on the local engine, then `mislab report SWEEP_DIR`.
    The designs keep ``show_progress: true`` (their default): the workers show no bar all the same,
    and a rerun counts its kept runs in the summary instead of one warning line per run."""
    sys.path.insert(0, str(ROOT / "tests"))
    from design_configs import selection_design

    from mislab.outputs import write_yaml

    raw = selection_design({"type": "staircase-2", "width": 24, "height": 18}, show_progress=True, chunk_pixels=16)
    raw["training"].update(steps=3, chunk_pixels=16)            # 64 training pixels: 4 blocks; 64 held out: 4
    scene_config = tmp_path / "selection.yaml"
    write_yaml(scene_config, raw)
    out = tmp_path / "sweep-selection"
    command = ["sweep", str(scene_config), "--grid", "seed=1,2", "--out", str(out), "--workers", "2"]
    first = _sweep_cli(command)
    assert first.returncode == 0, first.stderr
    assert "2 done" in first.stdout and "0 failed" in first.stdout
    assert "design light selection" not in first.stderr and "it/s" not in first.stderr    # no tqdm bar
    runs = sorted(path for path in out.iterdir() if path.name.startswith("seed-"))
    assert len(runs) == 2 and all(is_complete(path) for path in runs)
    metrics = [json.loads((path / "metrics.json").read_text()) for path in runs]
    assert [m["seed"] for m in metrics] == [1, 2] and metrics[0]["training"]["steps"] == 3
    assert metrics[0]["pixels"] == {"training": 64, "held_out": 64}
    info = json.loads((runs[0] / "run_info.json").read_text())
    assert info["overrides"] == ["seed=1"] and info["sweep_run"] == runs[0].name
    again = _sweep_cli(command)
    assert again.returncode == 0 and "2 kept" in again.stdout, again.stderr
    assert "kept (--resume)" not in again.stderr and runs[0].name not in again.stdout    # one summary line only
    report = _sweep_cli(["report", str(out)])
    assert report.returncode == 0, report.stderr
    text = (out / "report" / "report.md").read_text()
    assert "of kind design/light_selection in 1 group(s)" in text
    for name in ("learned-vs-nomax", "nomax-vs-uniform"):
        assert f"## equal-sample improvement: {name}" in text
    assert "| 2 |" in text                                           # the 2 seeds of the one group

    out_oned = tmp_path / "sweep-oned"
    oned = _sweep_cli(["sweep", "configs/design/oned.yaml", "--set", "training.samples=256", "--set",
                       "training.steps=3", "--set", "objectives=[optimal]", "--grid", "seed=1,2",
                       "--grid", "learned.scale=[0.3, 0.3],[0.2, 0.2]", "--out", str(out_oned)])
    assert oned.returncode == 0, oned.stderr
    assert "4 done" in oned.stdout and "design 1-D" not in oned.stderr
    report = _sweep_cli(["report", str(out_oned)])
    assert report.returncode == 0, report.stderr
    text = (out_oned / "report" / "report.md").read_text()
    assert "design/oned" in text and "in 2 group(s)" in text


def test_design_config_errors_name_the_run_and_key_before_any_work(tmp_path):
    sys.path.insert(0, str(ROOT / "tests"))
    from design_configs import selection_design

    from mislab.outputs import write_yaml

    path = tmp_path / "selection.yaml"
    write_yaml(path, selection_design({"type": "staircase-2", "width": 24, "height": 18}))
    out = tmp_path / "bad"
    with pytest.raises(ConfigError, match=r"sweep run training.pixel-fraction-1.5-\w+ \(training.pixel_fraction=1.5\)"
                                          r": .*key 'training.pixel_fraction'"):
        run_sweep(path, out, grid=["training.pixel_fraction=0.5,1.5"], workers=1)
    with pytest.raises(ConfigError, match=r"\(learned.technique.selection.grid=5\): .*key 'training.fixed\[0\]'"):
        run_sweep(path, out, grid=["learned.technique.selection.grid=4,5"], workers=1)
    assert not out.exists()                                       # nothing written, no reference rendered
    oned = tmp_path / "oned.yaml"
    oned.write_text((ROOT / "configs/design/oned.yaml").read_text())
    with pytest.raises(ConfigError, match=r"\(counts=\[1, 1\]\): .*key 'counts'"):
        run_sweep(oned, out, zipped=["counts=[1, 1, 1],[1, 1]"], workers=1)
    assert not out.exists()


def test_sweep_report_of_ratios_across_seeds_on_the_log_scale(tmp_path):
    """A rendering sweep: 2 seeds x a swept numeric technique parameter (hand-made runs with known
    ratios). The improvement's mean and both intervals are on the log scale, as the runs' own ratio
    intervals are (the arithmetic interval across 2 seeds went below 0 for a ratio of about 10)."""
    from scipy import stats

    from mislab.sweep.report import write_sweep_report

    key = "methods.0.techniques.0.selection.grid"
    ratios = {(1, 4): (12.0, 7.5, 19.2), (2, 4): (8.0, 5.0, 12.8), (1, 8): (6.0, 4.0, 9.0), (2, 8): (6.0, 3.0, 12.0)}
    runs = []
    for (seed, grid), (ratio, low, high) in ratios.items():
        name = f"seed-{seed}_grid-{grid}"
        folder = tmp_path / "sweep" / name
        folder.mkdir(parents=True)
        method = {"mse": 1.0, "mse_stderr": 0.1, "total_samples_per_pixel": 16}
        metrics = {"methods": {"a": method, "b": dict(method, mse=ratio)},
                   "comparisons": [{"name": "a-vs-b", "method": "a", "baseline": "b", "equal_sample_improvement": ratio,
                                    "equal_sample_improvement_ci95": [low, high], "same_total_samples": True,
                                    "equal_time_speedup": ratio / 2}]}
        (folder / "metrics.json").write_text(json.dumps(metrics))
        (folder / "run_info.json").write_text(json.dumps({"git_commit": "abc", "host": "h"}))
        (folder / MARKER).write_text(json.dumps({"marker_version": 1, "kind": "rendering"}))
        runs.append({"name": name, "overrides": [f"seed={seed}", f"{key}={grid}"], "values": {"seed": seed, key: grid}})
    (tmp_path / "sweep" / SWEEP_FILE).write_text(json.dumps({"sweep_id": "x", "swept_keys": ["seed", key], "runs": runs}))
    text = write_sweep_report(tmp_path / "sweep").read_text()
    assert f"| `{key}` | seeds | geometric mean | 95% across seeds | pooled per-run 95% |" in text
    t = stats.t.ppf(0.975, 1)
    # grid 4: ln 12 and ln 8; the runs' se of ln ratio = ln(high / low) / 3.92 (ln 2.56 for both)
    centre, spread = (math.log(12) + math.log(8)) / 2, abs(math.log(12) - math.log(8)) / math.sqrt(2)
    across = (math.exp(centre - t * spread / math.sqrt(2)), math.exp(centre + t * spread / math.sqrt(2)))
    pooled_half = 1.96 * math.sqrt(2 * (math.log(2.56) / 3.92) ** 2) / 2
    pooled = (math.exp(centre - pooled_half), math.exp(centre + pooled_half))
    row = (f"| 4 | 2 | {math.sqrt(96):.4g} | {across[0]:.4g} to {across[1]:.4g} | "
           f"{pooled[0]:.4g} to {pooled[1]:.4g} |")
    assert row in text, text
    # grid 8: the same ratio for both seeds -> a zero-width interval across seeds, the pooled one is not
    assert "| 8 | 2 | 6 | 6 to 6 |" in text
    charts = sorted(path.name for path in (tmp_path / "sweep" / "report" / "charts").iterdir())
    assert charts == ["equal-sample-improvement-a-vs-b--methods-0-techniques-0-selection-grid.png",
                      "equal-time-speedup-a-vs-b--methods-0-techniques-0-selection-grid.png"]
