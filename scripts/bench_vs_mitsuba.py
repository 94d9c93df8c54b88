"""mislab's render path against Mitsuba 3's ``direct`` integrator, measured in ONE run.

Usage:
    .venv/bin/python scripts/bench_vs_mitsuba.py [staircase-1 staircase-2 dining-room veach-mis]
        [--width 128 --height 96] [--rounds 3] [--threads 1 2] [--reference-spp 1024] [--dtype config]
        [--fresh-outputs] [--json out.json]

Mitsuba is an optional extra (``pip install mitsuba``). Its ``llvm_ad_rgb`` variant needs an LLVM
shared library (Debian: ``apt-get install libllvm19``; LLVM 15 aborts the process): the script looks
for one, and without it falls back to ``scalar_rgb`` and says so. One thread: ``drjit.set_thread_count``.

Per scene (the Table-1 config ``configs/table1/<scene>.yaml``: its scene, the techniques of the method
of its first comparison -- Train+Uni, Train+NoMax, Par+Sp, BSDF+Light --, samples per technique,
per_light and dtype), at the same resolution for both renderers:

* cost per technique sample, for 1 and 2 threads, best of ``--rounds`` (wall clock; CPU time beside, its own
  best; every round measures every thread count, interleaved):
  - Mitsuba: ``mi.render`` at spp = samples per technique (each spp is one emitter and one BSDF sample,
    power heuristic, its primary ray included), time / (pixels * spp * 2);
  - mislab: ``sample_direct_illumination`` (every technique's samples and pdfs at every sample, the
    shadow rays, f) over all shading points on ``threads`` pipeline threads, time / (points * K * M
    [* lights]) -- "render", into the same output tensors every round (``--fresh-outputs``: new ones, see
    FRESH_OUTPUTS_NOTE); and with each estimator (power, Direct, Progressive U=2; on as many threads as the render,
    the pixels cut into that many parts, one torch thread each: the same numbers as one thread, checked)
    added -- "end to end";
  - the ratio mislab / Mitsuba (the target of issue 10: at most 2).
* equal-error efficiency 1 / (relative MSE x time), relative MSE and time averaged over the rounds
  (one seed each), each renderer against ITS OWN high-sample reference (Mitsuba: ``--reference-spp``; mislab: the cached reference of the scene), relative MSE as
  in ``mislab.experiments.metrics`` over the interior pixels (``validate_mitsuba.comparison_mask``:
  Lambertian, away from edges and emitters -- Mitsuba has no normalized Phong BRDF); printed as
  mislab / Mitsuba for power, Direct and Progressive (1 thread).

The load average is printed: the machine may be shared; only ratios measured in one run mean much.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import re
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from mislab.config import load_config  # noqa: E402
from mislab.estimators import estimate  # noqa: E402
from mislab.experiments.metrics import image_metrics  # noqa: E402
from mislab.experiments.schema import ExperimentConfig  # noqa: E402
from mislab.parallel import map_in_threads  # noqa: E402
from mislab.scenes import build_scene, load_or_make_reference  # noqa: E402
from mislab.scenes.integrand import (make_per_light_techniques, make_scene_techniques,  # noqa: E402
                                     sample_direct_illumination, sample_per_light_problems)

SCENES = ("staircase-1", "staircase-2", "dining-room", "veach-mis")
SETTLE_S = 0.1
"""Pause after every Mitsuba render before anything else is timed: drjit's worker threads (nanothread,
``nt [i]``) keep spinning for a while after ``mi.render`` returns, in THIS process: timed right after it,
mislab's 2-thread render shared the 2 cores with a spinning drjit worker (per-thread CPU from
/proc/self/task/*/schedstat, staircase-1, 2 threads: the drjit worker ran 15-22 ms during mislab's
40-45 ms render, counted in mislab's process CPU time -- +35-55% per sample -- and taking a core).
Sleeping is neither wall nor CPU time of either renderer."""
ESTIMATORS = (("power", {"beta": 2.0}), ("direct", {}), ("progressive", {"update_step": 2}))
FRESH_OUTPUTS_NOTE = """mislab's render writes into the same (f, pdf) tensors in every round (``out=``), as Mitsuba's
renders get drjit's cached buffers: fresh outputs (``--fresh-outputs``) are newly mapped memory, a page fault
per 4 KiB on first write (~0.75 us each on the shared 2-core VM: 40 MB written fresh 10 ms, rewritten 2.4 ms;
veach-mis's float64 per-light outputs are 39 MB at 128x96, ~10% of its render)."""


def find_llvm() -> str | None:
    """The newest LLVM shared library (version >= 16: drjit needs >= 15 and LLVM 15 aborts the process)
    for drjit's LLVM backend, or None; ``$DRJIT_LIBLLVM_PATH`` wins."""
    if os.environ.get("DRJIT_LIBLLVM_PATH"):
        return os.environ["DRJIT_LIBLLVM_PATH"]
    best = None
    for path in glob.glob("/usr/lib/llvm-*/lib/libLLVM*.so*") + glob.glob("/usr/lib/*-linux-gnu/libLLVM*.so*"):
        match = re.search(r"libLLVM(?:-|\.so\.)(\d+)", os.path.basename(path))
        if match and int(match.group(1)) >= 16 and (best is None or int(match.group(1)) > best[0]):
            best = (int(match.group(1)), path)
    return best[1] if best else None


def setup_mitsuba():
    """(mitsuba, drjit, variant, note) or (None, None, None, reason)."""
    llvm = find_llvm()
    if llvm:
        os.environ.setdefault("DRJIT_LIBLLVM_PATH", llvm)
    try:
        import drjit as dr
        import mitsuba as mi
    except ImportError:
        return None, None, None, "mitsuba is not installed (pip install mitsuba)"
    variant, note = "scalar_rgb", "no usable LLVM library found (apt-get install libllvm19): scalar_rgb"
    if llvm and "llvm_ad_rgb" in mi.variants():
        try:
            mi.set_variant("llvm_ad_rgb")
            variant, note = "llvm_ad_rgb", f"llvm_ad_rgb with {llvm}"
        except Exception as error:  # noqa: BLE001 - report and fall back
            note = f"llvm_ad_rgb failed ({error}): scalar_rgb"
    if variant == "scalar_rgb":
        mi.set_variant("scalar_rgb")
    return mi, dr, variant, note


def timed(function):
    """(result, wall seconds, CPU seconds of this process)."""
    wall, cpu = time.perf_counter(), time.process_time()
    result = function()
    return result, time.perf_counter() - wall, time.process_time() - cpu


class MitsubaRenderer:
    """The scene exported to Mitsuba (``validate_mitsuba.export_scene``) and rendered by ``direct``."""

    def __init__(self, mi, dr, scene, folder: Path) -> None:
        from validate_mitsuba import export_scene

        self.mi, self.dr = mi, dr
        self.scene = mi.load_file(str(export_scene(scene, folder)))  # the exporter writes an XML file
        self.pixels = scene.camera.width * scene.camera.height

    def render(self, spp: int, threads: int, seed: int = 0) -> np.ndarray:
        self.dr.set_thread_count(threads)
        image = self.mi.render(self.scene, spp=spp, seed=seed)
        return np.asarray(image, dtype=np.float64)[..., :3]


class MislabRenderer:
    """The Table-1 config's headline techniques in mislab's scene: samples, then estimators."""

    def __init__(self, config: dict, scene, fresh_outputs: bool = False) -> None:
        # the config's dtype as the runner resolves it (float32 unless the config says otherwise)
        self.dtype = getattr(torch, config.get("dtype", ExperimentConfig.model_fields["dtype"].default))
        self.per_light = bool(config.get("per_light", False))
        # the techniques of the method of the config's first comparison (Table 1's headline pair)
        label = config["comparisons"][0]["method"]
        method = next(m for m in config["methods"] if m["label"] == label)
        specs = method["techniques"]
        self.label = label
        self.samples = int(method.get("samples_per_technique", config["budget"]["samples_per_technique"]))
        self.hits = scene.shading_points(self.dtype)
        self.scene = scene
        generator = torch.Generator().manual_seed(int(config.get("seed", 0)))
        make = make_per_light_techniques if self.per_light else make_scene_techniques
        self.techniques = make(scene, specs, generator, dtype=self.dtype)
        self.counts = [1] * len(specs)
        self.technique_count = len(specs)
        self.problems = scene.lights.count if self.per_light else 1
        self.technique_samples = self.hits.points.count * self.samples * sum(self.counts) * self.problems
        self.fresh_outputs = fresh_outputs
        problems = (self.problems,) if self.per_light else ()
        shape = (self.hits.points.count, *problems, self.samples, sum(self.counts))
        self.outputs = (torch.zeros(*shape, 3, dtype=self.dtype), torch.zeros(*shape, self.technique_count,
                                                                             dtype=self.dtype))  # mapped now

    def render(self, threads: int, seed: int, points=None):
        """(f, pdf) of every shading point (or of ``points``). The full render writes into the same output
        tensors every time (``out=``, as a renderer renders into its framebuffer and as drjit's allocator
        hands Mitsuba its cached buffers) unless ``fresh_outputs``: a fresh [P, (L,) K, M, 3 + N] output
        costs a page fault per 4 KiB on its first write (FRESH_OUTPUTS_NOTE)."""
        sample = sample_per_light_problems if self.per_light else sample_direct_illumination
        out = None
        if points is None and not self.fresh_outputs:
            out = self.outputs
        f, pdf, _ = sample(self.scene, self.hits.points if points is None else points, self.techniques, self.counts,
                           self.samples, torch.Generator().manual_seed(seed), workers=threads, out=out)
        return f, pdf

    def estimate(self, method: str, options: dict, f, pdf, threads: int = 1):
        """The estimator, each pixel's problems on their own: with ``threads`` > 1 the pixels are cut into
        ``threads`` contiguous parts estimated at once on that many threads (``map_in_threads``, the calling
        thread taking the first part; one torch thread each: torch's kernels release the GIL; torch's own
        intra-op threads were measured 2-20x slower on the shared 2-core machine). The estimators treat every pixel independently, so the
        result is the one-thread result exactly (checked here on every call's first round by the caller)."""
        if threads == 1 or f.shape[0] < 2 * threads:
            values = estimate(method, f, pdf, self.counts, **options)
        else:
            bounds = np.linspace(0, f.shape[0], threads + 1).astype(int)
            parts = map_in_threads(lambda rows: estimate(method, f[rows], pdf[rows], self.counts, **options),
                                   [slice(a, b) for a, b in zip(bounds[:-1], bounds[1:])], threads, torch_threads=1,
                                   caller_takes_first=True)
            values = torch.cat(parts)
        return values.sum(dim=1) if self.per_light else values


def measure(mitsuba: MitsubaRenderer, ours: MislabRenderer, threads_list, rounds: int) -> tuple[dict, dict, dict]:
    """Best-of-rounds timings: wall clock best of the rounds, CPU time best of the rounds (each on its own).
    Every round measures every thread count, Mitsuba then mislab per thread count, so both renderers and
    all thread counts see the same load (the machine's speed was seen to drift by 30-50% within seconds
    on the shared machine: thread counts measured one after the other compared two machine states).
    Also the images of every round at the first thread count (a different seed each), with times."""
    spp = ours.samples
    mitsuba_samples = mitsuba.pixels * spp * 2
    timings: dict = {}
    images: dict = {}

    def keep(key, wall, cpu, samples):
        best = timings.get(key)
        timings[key] = (wall, cpu, samples) if best is None else (min(wall, best[0]), min(cpu, best[1]), samples)

    warm_points = ours.hits.points.index(slice(0, min(ours.hits.points.count, 256)))
    for threads in threads_list:
        mitsuba.render(spp, threads)  # warm-up: kernel compilation, thread pools
        time.sleep(SETTLE_S)
        warm_f, warm_pdf = ours.render(threads, 0, warm_points)
        for method, options in ESTIMATORS:  # the estimators' kernels compiled (or loaded) before any timed call
            ours.estimate(method, options, warm_f, warm_pdf, threads)
    for number in range(rounds):
        for threads in threads_list:
            image, wall, cpu = timed(lambda: mitsuba.render(spp, threads, seed=1 + number))
            keep(("mitsuba", threads), wall, cpu, mitsuba_samples)
            time.sleep(SETTLE_S)  # drjit's workers stop spinning (see SETTLE_S)
            if threads == threads_list[0]:
                images.setdefault("mitsuba", []).append((image, wall))
            (f, pdf), wall, cpu = timed(lambda: ours.render(threads, 100 + number))
            keep(("render", threads), wall, cpu, ours.technique_samples)
            render_wall, render_cpu = wall, cpu
            for method, options in ESTIMATORS:
                values, wall, cpu = timed(lambda: ours.estimate(method, options, f, pdf, threads))
                if threads > 1 and number == 0:  # the pixels' parts on threads give the one-thread numbers exactly
                    single = ours.estimate(method, options, f, pdf, 1)
                    if not torch.equal(values, single):
                        raise AssertionError(f"{method}: the estimate on {threads} threads differs from one thread's "
                                             f"(max |difference| {(values - single).abs().max().item():.3g})")
                keep((method, threads), render_wall + wall, render_cpu + cpu, ours.technique_samples)
                if threads == threads_list[0]:
                    image = ours.hits.to_image(values.double(), add_emission=True).numpy()
                    images.setdefault(method, []).append((image, render_wall + wall))
            del f, pdf
    ns = {f"{key[0]}_{key[1]}": wall / samples * 1e9 for key, (wall, _, samples) in timings.items()}
    cpu_ns = {f"{key[0]}_{key[1]}": cpu / samples * 1e9 for key, (_, cpu, samples) in timings.items()}
    return ns, cpu_ns, images


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("scenes", nargs="*", default=list(SCENES))
    parser.add_argument("--width", type=int, default=128)
    parser.add_argument("--height", type=int, default=96)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--reference-spp", type=int, default=1024)
    parser.add_argument("--out", type=Path, default=ROOT / "runs" / "bench_vs_mitsuba")
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--dtype", choices=("config", "float32", "float64"), default="config",
                        help="mislab's dtype: the config's as the runner resolves it (default), or this one")
    parser.add_argument("--fresh-outputs", action="store_true",
                        help="mislab renders into new output tensors every round (as the Table-1 runner's chunks "
                             "today) instead of reusing them")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    mi, dr, variant, note = setup_mitsuba()
    if mi is None:
        print(f"bench_vs_mitsuba: {note}", file=sys.stderr)
        return 2
    print(f"Mitsuba {mi.__version__}, variant {variant} ({note}); torch threads in the samplers: 1; "
          f"mislab outputs {'fresh every round' if args.fresh_outputs else 'reused across rounds'}; "
          f"load average {os.getloadavg()} on {os.cpu_count()} CPUs", flush=True)
    results = {"variant": variant, "note": note, "fresh_outputs": args.fresh_outputs,
               "load_average_start": os.getloadavg(), "scenes": {}}
    for name in args.scenes:
        config = load_config(ROOT / "configs" / "table1" / f"{name}.yaml",
                             [f"scene.width={args.width}", f"scene.height={args.height}"]
                             + ([] if args.dtype == "config" else [f"dtype={args.dtype}"]))
        scene = build_scene(config["scene"], workers=max(args.threads))
        try:
            from validate_mitsuba import comparison_mask

            hits = scene.shading_points(torch.float64)
            interior, _ = comparison_mask(scene, hits)
            mitsuba = MitsubaRenderer(mi, dr, scene, args.out / name)
            ours = MislabRenderer(config, scene, fresh_outputs=args.fresh_outputs)
            ns, cpu_ns, images = measure(mitsuba, ours, args.threads, args.rounds)
            mitsuba_reference = mitsuba.render(args.reference_spp, max(args.threads), seed=12345)
        finally:
            scene.close()
        reference = load_or_make_reference(config["scene"], progress=True).image.numpy().astype(np.float64)
        def mean_error_and_time(renders, target):
            """relative MSE and time, each averaged over the rounds (heavy-tailed errors: the optimal
            estimators' rare outlier pixels)."""
            errors = [image_metrics(image, target, interior)["rel_mse"] for image, _ in renders]
            return float(np.mean(errors)), float(np.mean([seconds for _, seconds in renders]))

        mitsuba_error, mitsuba_time = mean_error_and_time(images.pop("mitsuba"), mitsuba_reference)
        mitsuba_efficiency = 1.0 / (mitsuba_error * mitsuba_time)
        efficiency = {}
        for method, renders in images.items():
            error, seconds = mean_error_and_time(renders, reference)
            efficiency[method] = {"rel_mse": error, "time_s": seconds,
                                  "efficiency_over_mitsuba": (1.0 / (error * seconds)) / mitsuba_efficiency}
        row = {"mislab_techniques": ours.label, "mitsuba_rel_mse_interior": mitsuba_error, "ns_per_technique_sample": ns, "cpu_ns_per_technique_sample": cpu_ns,
               "ratio_to_mitsuba": {key: value / ns[f"mitsuba_{key.rsplit('_', 1)[1]}"] for key, value in ns.items()
                                    if not key.startswith("mitsuba")},
               "points": ours.hits.points.count, "technique_samples": ours.technique_samples,
               "interior_pixels": int(interior.sum()), "mitsuba_rel_mse": mitsuba_error,
               "mitsuba_time_s": mitsuba_time, "efficiency": efficiency, "load_average": os.getloadavg()}
        results["scenes"][name] = row
        print(f"\n{name} ({args.width}x{args.height}, {ours.label}: {ours.hits.points.count} shading points, "
              f"{ours.samples} samples per technique, {ours.technique_count} techniques x {ours.problems} problem(s) per point, "
              f"{str(ours.dtype).replace('torch.', '')}; load {row['load_average'][0]:.2f})")
        ratio = row["ratio_to_mitsuba"]
        for threads in args.threads:
            print(f"  {threads} thread(s): ns per technique sample (wall; CPU) Mitsuba {ns[f'mitsuba_{threads}']:.0f}; "
                  f"{cpu_ns[f'mitsuba_{threads}']:.0f}, mislab render {ns[f'render_{threads}']:.0f}; "
                  f"{cpu_ns[f'render_{threads}']:.0f} (ratio {ratio[f'render_{threads}']:.2f}); end to end "
                  + ", ".join(f"{m} {ns[f'{m}_{threads}']:.0f} ({ratio[f'{m}_{threads}']:.2f})" for m, _ in ESTIMATORS))
        print(f"  equal-error efficiency over Mitsuba ({args.threads[0]} thread, 1 / (relMSE x time), "
              f"{row['interior_pixels']} interior pixels): "
              + ", ".join(f"{m} {e['efficiency_over_mitsuba']:.2f}x" for m, e in efficiency.items())
              + f"  (relMSE: Mitsuba {mitsuba_error:.3g} in {mitsuba_time:.3f} s; "
              + ", ".join(f"{m} {e['rel_mse']:.3g} in {e['time_s']:.3f} s" for m, e in efficiency.items()) + ")",
              flush=True)
    results["load_average_end"] = os.getloadavg()
    print(f"\nmislab / Mitsuba per technique sample, process CPU time (wall clock in brackets); load "
          f"{results['load_average_start'][0]:.2f} -> {results['load_average_end'][0]:.2f}")
    print("| scene | threads | Mitsuba ns CPU (wall) | render | power | Direct | Progressive U=2 |")
    print("|---|---|---|---|---|---|---|")
    for name, row in results["scenes"].items():
        ns, cpu = row["ns_per_technique_sample"], row["cpu_ns_per_technique_sample"]
        for threads in args.threads:
            mitsuba_wall, mitsuba_cpu = ns[f"mitsuba_{threads}"], cpu[f"mitsuba_{threads}"]
            cells = [f"{cpu[f'{key}_{threads}'] / mitsuba_cpu:.2f} ({ns[f'{key}_{threads}'] / mitsuba_wall:.2f})"
                     for key in ("render", "power", "direct", "progressive")]
            print(f"| {name} | {threads} | {mitsuba_cpu:.0f} ({mitsuba_wall:.0f}) | " + " | ".join(cells) + " |")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
