"""Benchmark the estimator hot path: balance, power vs Direct (accumulate + solve) vs Progressive (U = 1, 4)
vs cross-fit (folds 8), and how Direct's time and memory grow with the number of techniques N.

Default: 2^18 problems, K = 16 iterations, one sample per technique per iteration (M = N),
N in {2, 3, 4, 8, 16, 32, 64}, float32 and float64. Above N = 16 the batch shrinks by (16/N)^3
(Direct's work per problem grows like K N^3: K M = K N samples of N^2 / 2 FMAs each), so every N
costs about the same time; times are reported per problem and per sample.
Memory (``--memory``, on by default): for each N a fresh subprocess measures the peak resident
memory added by one Direct call on one chunk (``ru_maxrss`` after minus before; the input arrays
are allocated before), per problem, beside the input pdf bytes per problem (K M N numbers) and the
streaming state per problem of Direct (N^2 + N C), Progressive (4 N (N + C)) and cross-fit
(folds x 2 N (N + C)), read from the combiners' tensors after one block. The batch is processed in chunks so peak memory stays
bounded (``--chunk-mb`` caps the pdf array of one chunk; intermediates are a few times that).
Every chunk reuses the same synthetic data (the work per chunk is identical), so data generation is
not timed. Times are the best of ``--repeats`` runs over the whole batch (methods measured
round-robin), wall clock or process CPU time (``--clock``), with ``validate=False`` (the value checks
are timed separately as ``validation``, and with Direct and Progressive U = 4 as ``(value checks)``). ``direct:accumulate`` is Eq. 21-22 alone and
``direct:solve`` the solve alone (on the accumulated systems).

    .venv/bin/python scripts/bench_estimators.py            # full run (a few minutes on 2 cores)
    .venv/bin/python scripts/bench_estimators.py --quick    # smoke run (seconds)

Prints a table and writes JSON (``--output``, default runs/bench/estimators.json). A *sample* is one
technique sample, K x M per problem (what Kondapaneni et al. count for their C++/Eigen figures, which
are printed beside ours with the physical limit estimated for this machine: bytes read per sample
against a measured memory bandwidth, FLOPs per sample against the FMA rate from ``lscpu``'s flags).

    .venv/bin/python scripts/bench_estimators.py --threads 1 --clock cpu   # the README's figures
    .venv/bin/python scripts/bench_estimators.py --threads 1 --clock cpu --batch-log2 14 --techniques 2 4 8 16 32 64 --dtypes float64
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import resource
import subprocess
import sys
import time
from pathlib import Path

import torch

from mislab.estimators import WEIGHTINGS, WeightingContext, estimate, set_fused_accumulation, solve_alpha
from mislab.estimators.accumulate import total_sums
from mislab.estimators.validate import check_sample_arrays


def synthetic_chunk(problems: int, iterations: int, techniques: int, dtype: torch.dtype, seed: int = 0,
                    zero_pdfs: bool = False):
    """Random positive pdfs and integrand values with the package's shapes (M = N, counts all 1).
    ``zero_pdfs``: a quarter of the other techniques' pdfs set to 0 (own pdfs stay positive)."""
    generator = torch.Generator().manual_seed(seed)
    pdf = 0.1 + torch.rand(problems, iterations, techniques, techniques, generator=generator, dtype=dtype)
    if zero_pdfs:
        other = ~torch.eye(techniques, dtype=torch.bool)
        pdf = torch.where(other & (torch.rand(pdf.shape, generator=generator, dtype=dtype) < 0.25), 0.0, pdf)
    f = torch.rand(problems, iterations, techniques, generator=generator, dtype=dtype)
    return f, pdf


AUTHORS_SAMPLES_PER_SECOND = {3: 5.3e7, 8: 2.3e7, 16: 1.2e7}
"""The paper's authors' C++/Eigen Direct estimator, one core, K = 16 (samples per second, from issue 10)."""


def machine_limits(dtype: torch.dtype) -> dict:
    """Measured memory bandwidth (a torch copy of 256 MB: bytes read + written per second, best of 5) and
    the peak FMA rate (vector lanes from the CPU flags x 2 FMA units x the clock from /proc/cpuinfo)."""
    values = torch.rand(2**25, dtype=torch.float64).to(dtype)
    target = torch.empty_like(values)
    best = float("inf")
    for _ in range(5):
        start = time.perf_counter()
        target.copy_(values)
        best = min(best, time.perf_counter() - start)
    bandwidth = 2 * values.numel() * values.element_size() / best
    flags = open("/proc/cpuinfo").read() if os.path.exists("/proc/cpuinfo") else ""
    megahertz = [float(value) for value in re.findall(r"cpu MHz\s*:\s*([0-9.]+)", flags)] or [2000.0]
    vector_bits = 512 if " avx512f" in flags else 256 if " avx2" in flags else 128
    lanes = vector_bits // (8 * values.element_size())
    fma_per_second = lanes * 2 * max(megahertz) * 1e6
    return dict(read_bandwidth_bytes_per_s=bandwidth, fma_per_second=fma_per_second, vector_bits=vector_bits,
                clock_mhz=max(megahertz))


def direct_work_per_sample(techniques: int, channels: int, itemsize: int) -> tuple[int, int]:
    """Bytes read and FMAs per technique sample of the Direct accumulation (Eq. 21-22): the N pdfs and C
    values of f; q = n . p (N), W = p/q (N), f S (C), W W^T (N (N + 1) / 2), W (f S)^T (N C), sums (N + C)."""
    fmas = 2 * techniques + channels + techniques * (techniques + 1) // 2 + techniques * channels + techniques + channels
    return (techniques + channels) * itemsize, fmas


def timed(function, clock: str) -> float:
    """Seconds for one call: wall clock, or CPU time of this process (summed over its threads)."""
    now = time.perf_counter if clock == "wall" else time.process_time
    start = now()
    function()
    return now() - start


def run(args: argparse.Namespace) -> list[dict]:
    rows = []
    for dtype_name in args.dtypes:
        dtype = getattr(torch, dtype_name)
        itemsize = torch.finfo(dtype).bits // 8
        for techniques in args.techniques:
            problems = problems_for(args.batch_log2, techniques)
            counts = (1,) * techniques
            pdf_bytes_per_problem = args.iterations * techniques * techniques * itemsize
            chunk = min(problems, max(1, int(args.chunk_mb * 2**20 // pdf_bytes_per_problem)))
            chunk = 2 ** (chunk.bit_length() - 1)  # a power of two dividing the batch
            chunks = problems // chunk
            f, pdf = synthetic_chunk(chunk, args.iterations, techniques, dtype, zero_pdfs=args.zero_pdfs)

            def over_batch(function):
                def whole():
                    for _ in range(chunks):
                        function()
                return whole

            f_channels = f.unsqueeze(-1)

            def accumulate_only():
                matrix, contributions, _, _ = total_sums(f_channels, pdf, counts, with_vectors=False)
                return matrix, contributions

            matrix, contributions = accumulate_only()
            matrix, contributions = matrix / args.iterations, contributions / args.iterations
            compiled = {}
            if args.compile and techniques in args.compile:
                # opt-in: Eq. 21-22 fused by torch.compile (inductor; compile time is not timed)
                start = time.perf_counter()
                set_fused_accumulation(True)
                fused_value = estimate("direct", f, pdf, counts, validate=False)
                set_fused_accumulation(False)
                eager_value = estimate("direct", f, pdf, counts, validate=False)
                difference = float(((fused_value - eager_value).abs() / eager_value.abs().clamp(min=1e-30)).max())
                print(f"  (torch.compile of the accumulation took {time.perf_counter() - start:.0f} s; "
                      f"max relative difference fused vs eager direct estimate: {difference:.1e})")

                def fused_direct():
                    set_fused_accumulation(True)
                    try:
                        return estimate("direct", f, pdf, counts, validate=False)
                    finally:
                        set_fused_accumulation(False)

                compiled["direct (fused accumulation)"] = fused_direct
            methods = {
                "balance": lambda: estimate("balance", f, pdf, counts, validate=False),
                "power": lambda: estimate("power", f, pdf, counts, validate=False),
                "direct": lambda: estimate("direct", f, pdf, counts, validate=False),
                "direct (value checks)": lambda: estimate("direct", f, pdf, counts),
                "direct:accumulate": accumulate_only,
                "direct:solve": lambda: solve_alpha(matrix, contributions),
                "progressive U=1": lambda: estimate("progressive", f, pdf, counts, update_step=1, validate=False),
                "progressive U=4": lambda: estimate("progressive", f, pdf, counts, update_step=4, validate=False),
                "progressive U=4 (value checks)": lambda: estimate("progressive", f, pdf, counts, update_step=4),
                "cross-fit": lambda: estimate("cross-fit", f, pdf, counts, validate=False),
                "validation": lambda: check_sample_arrays(f, pdf, counts, check_values=True),
                **compiled,
            }
            for function in methods.values():
                function()  # warm-up
            # round-robin over the methods so that load from other processes hits all of them alike
            timings = {name: float("inf") for name in methods}
            for _ in range(args.repeats):
                for name, function in methods.items():
                    timings[name] = min(timings[name], timed(over_batch(function), args.clock))
            limits = machine_limits(dtype)
            bytes_per_sample, fmas_per_sample = direct_work_per_sample(techniques, 1, itemsize)
            limit_seconds_per_sample = max(bytes_per_sample / limits["read_bandwidth_bytes_per_s"],
                                           fmas_per_sample / limits["fma_per_second"])
            samples = problems * args.iterations * techniques  # technique samples: K x M per problem
            memory = memory_probe(techniques, dtype_name, chunk, args.iterations) if args.memory else {}
            for name, seconds in timings.items():
                rows.append(
                    dict(
                        **memory,
                        dtype=dtype_name,
                        N=techniques,
                        method=name,
                        seconds=seconds,
                        ns_per_problem=seconds / problems * 1e9,
                        ratio_to_balance=seconds / timings["balance"],
                        ratio_to_direct=seconds / timings["direct"],
                        samples_per_second=samples / seconds,
                        authors_samples_per_second=AUTHORS_SAMPLES_PER_SECOND.get(techniques),
                        limit_samples_per_second=1.0 / limit_seconds_per_sample,
                        bytes_per_sample=bytes_per_sample,
                        fmas_per_sample=fmas_per_sample,
                        **limits,
                        problems=problems,
                        iterations=args.iterations,
                        chunk=chunk,
                    )
                )
            print_rows([r for r in rows if r["dtype"] == dtype_name and r["N"] == techniques], header=not rows[:-len(timings)])
    return rows


def problems_for(batch_log2: int, techniques: int) -> int:
    """2^batch_log2 problems up to N = 16, then fewer by (16/N)^3 (at least 2^8): about equal work per N."""
    if techniques <= 16:
        return 2**batch_log2
    shrink = (techniques // 16) ** 3
    return max(2**8, 2**batch_log2 // shrink)


def state_numbers(techniques: int, dtype: torch.dtype, channels: int = 1) -> dict:
    """Numbers of streaming state per problem of Direct, Progressive and cross-fit, read from their
    combiners' tensors after one block of 2 iterations on 4 problems."""
    f, pdf = synthetic_chunk(4, 2, techniques, dtype)
    counts = (1,) * techniques
    numbers = {}
    for label, raw in (("direct", {"method": "direct"}), ("progressive", {"method": "progressive"}),
                       ("cross-fit", {"method": "cross-fit"})):
        spec = WEIGHTINGS.parse(raw)
        combiner = spec.entry.combiner(spec, WeightingContext(techniques=techniques, counts=counts))
        combiner.update(f[..., None].expand(*f.shape, channels), pdf)
        tensors = [value for value in tensors_held_by(combiner) if value.shape[:1] == (4,)]
        numbers[f"state_numbers_{label}"] = sum(value.numel() for value in tensors) // 4
    return numbers


def tensors_held_by(obj, depth: int = 0) -> list[torch.Tensor]:
    """Every tensor attribute of a combiner (and of its accumulator), once."""
    found = []
    for value in vars(obj).values():
        if isinstance(value, torch.Tensor):
            found.append(value)
        elif depth < 2 and hasattr(value, "__dict__") and not isinstance(value, type):
            found += tensors_held_by(value, depth + 1)
    return found


def memory_probe(techniques: int, dtype_name: str, chunk: int, iterations: int) -> dict:
    """Peak resident memory added by one Direct call on ``chunk`` problems, per problem, in a fresh
    subprocess (so earlier allocations do not hide it; the inputs are filled in place, without
    temporaries, so the high-water mark before the call is the inputs themselves -- a call that
    allocates less than the import-time peak reads as 0); with the input bytes and the streaming state."""
    code = (f"import json, resource, torch, sys; sys.path.insert(0, {str(Path(__file__).parent)!r}); "
            f"from mislab.estimators import estimate; torch.set_num_threads(1); "
            f"pdf = torch.empty({chunk}, {iterations}, {techniques}, {techniques}, dtype=torch.{dtype_name}).uniform_(0.1, 1.1); "
            f"f = torch.empty({chunk}, {iterations}, {techniques}, dtype=torch.{dtype_name}).uniform_(); "
            f"estimate('direct', f[:1], pdf[:1], (1,) * {techniques}, validate=False); "
            f"before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss; "
            f"estimate('direct', f, pdf, (1,) * {techniques}, validate=False); "
            f"after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss; print(json.dumps([before, after]))")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=os.environ)
    if result.returncode:
        raise RuntimeError(f"memory probe for N = {techniques} failed: {result.stderr[-2000:]}")
    before, after = json.loads(result.stdout.strip().splitlines()[-1])
    itemsize = torch.finfo(getattr(torch, dtype_name)).bits // 8
    return dict(direct_peak_bytes_per_problem=(after - before) * 1024 / chunk,
                input_pdf_bytes_per_problem=iterations * techniques * techniques * itemsize,
                **state_numbers(techniques, getattr(torch, dtype_name)))


def print_rows(rows: list[dict], header: bool) -> None:
    if header:
        print(f"{'dtype':8} {'N':>3} {'method':34} {'seconds':>9} {'ns/problem':>11} {'x balance':>9} "
              f"{'x direct':>8} {'samples/s':>9}")
    for row in rows:
        print(
            f"{row['dtype']:8} {row['N']:>3} {row['method']:34} {row['seconds']:9.4f} "
            f"{row['ns_per_problem']:11.1f} {row['ratio_to_balance']:9.2f} {row['ratio_to_direct']:8.2f} "
            f"{row['samples_per_second']:9.2e}"
        )
    direct = [row for row in rows if row["method"] == "direct"]
    for row in direct:
        if "direct_peak_bytes_per_problem" in row:
            print(f"  memory N={row['N']} {row['dtype']}: Direct call peak +{row['direct_peak_bytes_per_problem'] / 1024:.1f} KiB "
                  f"per problem (input pdf {row['input_pdf_bytes_per_problem'] / 1024:.1f} KiB); streaming state per "
                  f"problem (numbers): direct {row['state_numbers_direct']}, progressive {row['state_numbers_progressive']}, "
                  f"cross-fit {row['state_numbers_cross-fit']}")
        authors = row["authors_samples_per_second"]
        versus = f", {row['samples_per_second'] / authors:.2f}x the authors' C++/Eigen {authors:.1e}" if authors else ""
        print(f"  direct {row['dtype']} N={row['N']}: {row['samples_per_second']:.2e} samples/s{versus}; physical "
              f"limit ~{row['limit_samples_per_second']:.1e} samples/s ({row['bytes_per_sample']} B and "
              f"{row['fmas_per_sample']} FMA per sample vs {row['read_bandwidth_bytes_per_s'] / 1e9:.1f} GB/s (copy), "
              f"{row['fma_per_second'] / 1e9:.0f} GFMA/s at {row['vector_bits']}-bit)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batch-log2", type=int, default=18, help="number of problems = 2^this (default 18)")
    parser.add_argument("--iterations", type=int, default=16, help="K (default 16)")
    parser.add_argument("--techniques", type=int, nargs="+", default=[2, 3, 4, 8, 16, 32, 64], help="values of N")
    parser.add_argument("--no-memory", dest="memory", action="store_false", help="skip the memory probes")
    parser.add_argument("--dtypes", nargs="+", default=["float32", "float64"], choices=["float32", "float64"])
    parser.add_argument("--repeats", type=int, default=3, help="best of this many runs (default 3)")
    parser.add_argument("--chunk-mb", type=float, default=128.0, help="max MB of the pdf array per chunk")
    parser.add_argument("--threads", type=int, default=None, help="torch.set_num_threads (default: torch's)")
    parser.add_argument("--clock", choices=["wall", "cpu"], default="wall",
                        help="wall clock, or process CPU time (steadier on a shared machine with --threads 1)")
    parser.add_argument("--compile", type=int, nargs="*", default=[], metavar="N",
                        help="also time a torch.compile-fused accumulation for these N (opt-in experiment)")
    parser.add_argument("--output", type=Path, default=Path("runs/bench/estimators.json"))
    parser.add_argument("--zero-pdfs", action="store_true",
                        help="set a quarter of the pdfs to 0 (as in renderers: a BSDF sample that misses the light)")
    parser.add_argument("--quick", action="store_true", help="smoke run: 2^12 problems, N in {2, 4}, 1 repeat")
    args = parser.parse_args()
    if args.quick:
        args.batch_log2, args.techniques, args.repeats = 12, [2, 4], 1
    if args.threads:
        torch.set_num_threads(args.threads)
    uptime = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip() if os.path.exists("/usr/bin/uptime") else ""
    print(f"shared machine, load at start: {uptime}")
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, {args.clock} clock, "
          f"2^{args.batch_log2} problems (fewer by (16/N)^3 above N = 16), K = {args.iterations}, M = N")
    rows = run(args)
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    n2 = [r for r in rows if r["N"] == 2 and r["method"] == "direct"]
    for row in n2:
        print(f"direct / balance at N=2 ({row['dtype']}): {row['ratio_to_balance']:.2f}x")
    for row in rows:
        if row["method"] == "progressive U=4":
            print(f"progressive U=4 / direct ({row['dtype']}, N={row['N']}): {row['ratio_to_direct']:.2f}x")
    print(f"peak resident memory: {peak_mb:.0f} MB")
    args.output.parent.mkdir(parents=True, exist_ok=True)
    summary = dict(
        torch=torch.__version__,
        threads=torch.get_num_threads(),
        machine=platform.machine(),
        peak_resident_mb=peak_mb,
        settings=dict(batch_log2=args.batch_log2, iterations=args.iterations, techniques=args.techniques,
                      dtypes=args.dtypes, repeats=args.repeats, chunk_mb=args.chunk_mb, clock=args.clock),
        direct_over_balance_at_n2={r["dtype"]: r["ratio_to_balance"] for r in n2},
        load_at_start=uptime,
        rows=rows,
    )
    args.output.write_text(json.dumps(summary, indent=2))
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
