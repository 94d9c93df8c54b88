"""The trained light-selection table cache (mislab.techniques.table_cache): bit-identical tables and
runs with the cache cold, warm and off; a damaged entry heals with a one-line warning; a sweep
trains a table shared by its runs once."""

import json
import logging
from pathlib import Path

import numpy as np
import pytest
import torch

import mislab.techniques.light_selection as light_selection
from mislab.techniques.geometry import QuadLights
from mislab.techniques.light_selection import nomax_selection, trained_selection
from mislab.techniques.table_cache import TableCache, table_key, use_table_cache

pytestmark = pytest.mark.usefixtures("single_torch_thread")
ROOT = Path(__file__).resolve().parents[1]

LIGHTS = QuadLights(torch.tensor([[0.0, 2.0, 0.0], [1.0, 2.0, 1.0], [-1.0, 1.5, 0.5]]),
                    torch.tensor([[0.5, 0.0, 0.0]] * 3), torch.tensor([[0.0, 0.0, 0.5]] * 3),
                    torch.tensor([[4.0, 4.0, 4.0], [1.0, 2.0, 3.0], [0.5, 0.5, 0.5]]))
BOUNDS = torch.tensor([[-2.0, 0.0, -2.0], [2.0, 2.5, 2.0]])


@pytest.fixture
def counted(monkeypatch):
    """Counts the calls of train_light_table (the training itself)."""
    calls = []
    original = light_selection.train_light_table

    def counting(*arguments, **options):
        calls.append(1)
        return original(*arguments, **options)

    monkeypatch.setattr(light_selection, "train_light_table", counting)
    return calls


def _train(cache, lights=LIGHTS, seed=5, build=trained_selection, grid=4, floor=1e-3):
    generator = torch.Generator().manual_seed(seed)
    with use_table_cache(cache):
        selection = build(lights, BOUNDS, grid, 16, generator, floor)
    return selection.table, torch.rand(4, generator=generator)   # the generator's next draws too


def test_tables_are_bit_identical_cold_warm_and_off_and_nomax_shares_the_entry(tmp_path, counted):
    cache = TableCache(tmp_path / "tables")
    off_table, off_next = _train(None)
    assert len(counted) == 1
    cold_table, cold_next = _train(cache)
    warm_table, warm_next = _train(cache)
    nomax_table, _ = _train(cache, build=nomax_selection)
    assert len(counted) == 2                                    # cold trained; warm and NoMax loaded
    assert [event["source"] for event in cache.events] == ["trained", "cache", "cache"]
    for table, following in ((cold_table, cold_next), (warm_table, warm_next)):
        assert torch.equal(table, off_table) and table.dtype == off_table.dtype
        assert torch.equal(following, off_next)                 # generator restored to its after-training state
    assert torch.equal(nomax_table, light_selection.nomax_table(off_table))
    assert len(list((tmp_path / "tables").iterdir())) == 1
    float64_table, _ = _train(cache, lights=LIGHTS.to(torch.float64))
    assert float64_table.dtype == torch.float64 and len(counted) == 3


def test_key_holds_everything_that_determines_the_table():
    base = table_key(LIGHTS, BOUNDS, (4, 4, 4), 16, torch.Generator().manual_seed(5), 1e-3)
    moved = QuadLights(LIGHTS.corner + 0.01, LIGHTS.edge_u, LIGHTS.edge_v, LIGHTS.radiance)
    variants = [table_key(LIGHTS, BOUNDS, (4, 4, 4), 16, torch.Generator().manual_seed(6), 1e-3),
                table_key(LIGHTS, BOUNDS, (4, 4, 2), 16, torch.Generator().manual_seed(5), 1e-3),
                table_key(LIGHTS, BOUNDS, (4, 4, 4), 8, torch.Generator().manual_seed(5), 1e-3),
                table_key(LIGHTS, BOUNDS, (4, 4, 4), 16, torch.Generator().manual_seed(5), 0.0),
                table_key(LIGHTS.to(torch.float64), BOUNDS, (4, 4, 4), 16, torch.Generator().manual_seed(5), 1e-3),
                table_key(moved, BOUNDS, (4, 4, 4), 16, torch.Generator().manual_seed(5), 1e-3),
                table_key(LIGHTS, BOUNDS * 2, (4, 4, 4), 16, torch.Generator().manual_seed(5), 1e-3)]
    assert all(variant != base for variant in variants)
    assert base == table_key(LIGHTS, BOUNDS.clone(), (4, 4, 4), 16, torch.Generator().manual_seed(5), 1e-3)


@pytest.mark.parametrize("damage", ["truncate", "edit", "meta"])
def test_damaged_entry_heals_with_a_one_line_warning(tmp_path, counted, caplog, damage):
    cache = TableCache(tmp_path / "tables")
    expected, _ = _train(cache)
    entry = next((tmp_path / "tables").iterdir())
    if damage == "truncate":
        (entry / "table.npz").write_bytes((entry / "table.npz").read_bytes()[:100])
    elif damage == "edit":
        with np.load(entry / "table.npz") as data:
            arrays = {name: data[name].copy() for name in data.files}
        arrays["table"][0, 0] += 0.25
        np.savez(entry / "table.npz", **arrays)
    else:
        meta = json.loads((entry / "meta.json").read_text())
        meta["training_samples"] = 99
        (entry / "meta.json").write_text(json.dumps(meta))
    with caplog.at_level(logging.WARNING, logger="mislab.techniques.table_cache"):
        healed, _ = _train(cache)
    warnings = [record.getMessage() for record in caplog.records if record.levelno == logging.WARNING]
    assert len(warnings) == 1 and "\n" not in warnings[0]
    assert str(entry) in warnings[0] and "training it again" in warnings[0]
    assert len(counted) == 2 and torch.equal(healed, expected)
    caplog.clear()
    again, _ = _train(cache)                                     # healed: loads silently
    assert len(counted) == 2 and torch.equal(again, expected) and not caplog.records


TABLE_TECHNIQUE = {"type": "light", "selection": {"type": "trained", "grid": 4, "training_samples": 4},
                   "point": "spherical"}
NOMAX_TECHNIQUE = {"type": "light", "selection": {"type": "nomax", "grid": 4, "training_samples": 4},
                   "point": "spherical"}


def _rendering_config(tables: dict) -> dict:
    uniform = {"type": "light", "selection": "uniform", "point": "spherical"}
    return {"name": "tables", "scene": {"type": "staircase-2", "width": 16, "height": 12}, "seed": 1,
            "reference": {"light_samples": 4, "batches": 2}, "tables": tables,
            "budget": {"samples_per_technique": 2, "equal_time": False},
            "methods": [{"label": "Direct Train+NoMax", "techniques": [TABLE_TECHNIQUE, NOMAX_TECHNIQUE],
                         "weighting": {"method": "direct"}, "weight_map": False},
                        {"label": "balance Train+Uni", "techniques": [TABLE_TECHNIQUE, uniform],
                         "weighting": {"method": "balance"}, "weight_map": False}]}


def _without_timings(value):
    """Everything but the times (keys ending in ``_s`` or ``seconds``, time stamps)."""
    if isinstance(value, dict):
        return {key: _without_timings(item) for key, item in value.items()
                if not (key.endswith("_s") or key.endswith("seconds") or key.endswith("_utc"))}
    if isinstance(value, list):
        return [_without_timings(item) for item in value]
    return value


def _metrics(folder: Path) -> tuple[dict, list[str]]:
    data = json.loads((folder / "metrics.json").read_text())
    sources = [event["source"] for event in data["timing"].pop("light_tables")]
    return _without_timings({key: value for key, value in data.items() if key not in ("run_info", "name")}), sources


def test_rendering_metrics_identical_with_the_cache_cold_warm_and_off(tmp_path):
    from mislab.experiments.runner import run_config

    root = str(tmp_path / "tables")
    results = {}
    for case, tables in (("off", {"cache": False}), ("cold", {"root": root}), ("warm", {"root": root})):
        run_config(_rendering_config(tables), tmp_path / case)
        results[case] = _metrics(tmp_path / case)
    assert results["off"][1] == [] and results["cold"][1] == ["trained", "cache"]   # NoMax: the same training
    assert results["warm"][1] == ["cache", "cache"]
    assert results["off"][0]["methods"] and results["off"][0]["methods"] == results["cold"][0]["methods"]
    assert results["off"][0] == results["cold"][0] == results["warm"][0]


@pytest.mark.parametrize("engine", ["local", "dask"])
def test_sweep_of_two_runs_sharing_a_table_trains_it_once(tmp_path, engine, request):
    """A sweep over a weighting option at a fixed run seed: both runs use the same Trained table (the
    same training seed); its task trains it once, the runs load it (counted in their metrics)."""
    from mislab.outputs import write_yaml
    from mislab.sweep import run_sweep

    config = tmp_path / "tables.yaml"
    raw = _rendering_config({})
    raw["methods"][1]["weighting"] = {"method": "power", "beta": 2}
    raw["methods"][1]["label"] = "power"
    write_yaml(config, raw)
    options = {"client": request.getfixturevalue("dask_client")} if engine == "dask" else {"workers": 2}
    outcome = run_sweep(config, tmp_path / "sweep", grid=["methods.'power'.weighting.beta=2,3"], engine=engine,
                        tables_root=str(tmp_path / "tables"), **options)
    assert outcome.count("done") == 2, outcome.results
    assert len(outcome.shared) == 1 and outcome.tables_trained() == 1
    runs = [_metrics(tmp_path / "sweep" / result["name"]) for result in outcome.results]
    assert [sources for _, sources in runs] == [["cache", "cache"]] * 2          # no run trained a table
    assert len(list((tmp_path / "tables").iterdir())) == 1
    again = run_sweep(config, tmp_path / "sweep2", grid=["methods.'power'.weighting.beta=2,3"], engine=engine,
                      tables_root=str(tmp_path / "tables"), **options)
    assert again.tables_trained() == 0 and len(again.shared) == 1               # warm: none trained
    first, second = (_metrics(tmp_path / "sweep2" / result["name"])[0] for result in again.results)
    assert runs[0][0]["methods"] == first["methods"] and runs[1][0]["methods"] == second["methods"]


def test_triangle_lights_get_their_own_entry_and_their_own_table(tmp_path, counted):
    """A triangle emitter with the corner and edges of a quad is another light (half the area, other points):
    the cache must not hand it the quad's table (the key holds the light kind)."""
    from mislab.techniques.geometry import TriangleLights
    triangles = TriangleLights(LIGHTS.corner, LIGHTS.edge_u, LIGHTS.edge_v, LIGHTS.radiance)
    cache = TableCache(tmp_path / "tables")
    quad_table, _ = _train(cache)
    triangle_table, _ = _train(cache, lights=triangles)
    triangle_off, _ = _train(None, lights=triangles)
    assert len(counted) == 3 and torch.equal(triangle_table, triangle_off)
    assert not torch.equal(triangle_table, quad_table)
