"""The numba kernels (mislab.estimators.numba_kernels) against the eager torch code they replace.

Every comparison runs the same public call twice, kernels on and off, on random and adversarial
inputs (zero pdfs, all-zero samples, a duplicated technique = singular A, K = 1, f = 0, overflow-scale
pdfs, subnormal pdfs, colour channels, batch dims, float32 and float64): equal to rounding. Autograd
through estimate must bypass the kernels and keep working.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mislab.estimators import OptimalMISAccumulator, ProgressiveMISAccumulator, estimate, solve_alpha
from mislab.estimators import numba_kernels
from mislab.estimators.numba_kernels import compiled_kernels

pytestmark = pytest.mark.skipif(numba_kernels.numba is None, reason="numba not installed")

TOLERANCE = {torch.float64: 1e-10, torch.float32: 2e-4}


def both(function):
    with compiled_kernels(True):
        fast = function()
    with compiled_kernels(False):
        eager = function()
    return fast, eager


def assert_close(fast: torch.Tensor, eager: torch.Tensor, dtype: torch.dtype) -> None:
    assert fast.shape == eager.shape and fast.dtype == eager.dtype
    assert bool(torch.isfinite(fast).all())
    scale = eager.abs().amax().clamp(min=1e-30)
    assert float((fast - eager).abs().amax() / scale) < TOLERANCE[dtype]


def samples(dtype, batch=(5, 3), iterations=6, techniques=3, channels=None, seed=0, case="random"):
    generator = torch.Generator().manual_seed(seed)
    pdf = 0.05 + torch.rand(*batch, iterations, techniques, techniques, generator=generator, dtype=torch.float64)
    shape = (*batch, iterations, techniques) + ((channels,) if channels else ())
    f = torch.rand(shape, generator=generator, dtype=torch.float64) + 0.1
    if case == "zero-pdfs":  # some other techniques' pdfs 0, and whole samples with every pdf 0 (f 0 there)
        pdf = torch.where(torch.rand(pdf.shape, generator=generator, dtype=torch.float64) < 0.3, 0.0, pdf)
        pdf[..., 0, 0, :] = 0.0
    elif case == "duplicate" and techniques > 1:  # technique N duplicates technique 1: <A> singular
        pdf[..., -1] = pdf[..., 0]
    elif case == "f-zero":
        f = torch.zeros_like(f)
    elif case == "huge":
        pdf = pdf * 1e300 if dtype == torch.float64 else pdf * 1e36
    elif case == "subnormal":  # subnormal pdfs and f of the same scale (estimates of order 1)
        factor = 1e-310 if dtype == torch.float64 else 1e-40
        pdf, f = pdf * factor, f * factor
    return f.to(dtype), pdf.to(dtype)


CASES = ["random", "zero-pdfs", "duplicate", "f-zero", "huge", "subnormal"]


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("case", CASES)
# 3 to 9 rows (N + C + 1): the one-pass Gram of each count; 8 + 3 + 1 and 17 + 1 + 1 rows >= GRAM_PAIRS_FROM (two
# columns per pass; even and odd counts); 17 >= POOLED_ROWS_BY_SAMPLE_FROM: q per sample first, then the scaled
# transposition
@pytest.mark.parametrize("techniques,channels", [(1, None), (2, None), (3, None), (2, 3), (3, 3), (4, 3), (7, None),
                                                 (8, 3), (17, None)])
def test_direct_and_accumulator_match_eager(dtype, case, techniques, channels):
    f, pdf = samples(dtype, techniques=techniques, channels=channels, case=case)
    counts = (1,) * techniques
    fast, eager = both(lambda: estimate("direct", f, pdf, counts))
    assert_close(fast, eager, dtype)
    fast, eager = both(lambda: estimate("direct", f, pdf, counts, regularization=0.05))
    assert_close(fast, eager, dtype)

    def streamed():
        accumulator = OptimalMISAccumulator(counts)
        accumulator.update(f[..., :2, :, :] if channels else f[..., :2, :], pdf[..., :2, :, :])
        accumulator.update(f[..., 2:, :, :] if channels else f[..., 2:, :], pdf[..., 2:, :, :])
        return torch.cat([accumulator.technique_matrix().flatten(), accumulator.contributions().flatten(),
                          accumulator.estimate().flatten(), accumulator.balance_estimate().flatten()])

    fast, eager = both(streamed)
    assert_close(fast, eager, dtype)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_direct_other_counts_and_k1(dtype):
    f, pdf = samples(dtype, batch=(4,), iterations=1, techniques=3)
    pdf = torch.cat([pdf, pdf[..., :1, :]], -2)  # M = 4 samples: counts (2, 1, 1)
    f = torch.cat([f, f[..., :1]], -1)
    fast, eager = both(lambda: estimate("direct", f, pdf, (2, 1, 1)))
    assert_close(fast, eager, dtype)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("size", [1, 2, 5, 12])
def test_solve_matches_eager(dtype, size):
    generator = torch.Generator().manual_seed(size)
    points = torch.rand(64, 3 * size, size, generator=generator, dtype=torch.float64)
    matrix = points.transpose(-1, -2) @ points
    matrix[:8, :, -1] = matrix[:8, :, 0]  # singular: a duplicated technique
    matrix[:8, -1, :] = matrix[:8, 0, :]
    matrix[8:12] = 0.0  # all-zero system -> alpha 0
    columns = torch.rand(64, size, 2, generator=generator, dtype=torch.float64)
    columns[:8, -1] = columns[:8, 0]  # consistent
    matrix, columns = matrix.to(dtype), columns.to(dtype)
    for options in ({}, {"regularization": 0.1}, {"rcond": 1e-3}):
        fast, eager = both(lambda: solve_alpha(matrix, columns, **options))
        assert bool((fast[8:12] == 0).all())
        # the Direct estimate sum(alpha) is what must agree (singular systems: alpha itself is not unique)
        assert_close(fast.sum(-2), eager.sum(-2), dtype)
        assert_close(fast[12:], eager[12:], dtype)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("case", ["random", "zero-pdfs", "duplicate", "f-zero", "huge"])
@pytest.mark.parametrize("techniques,channels", [(2, None), (3, 3), (5, None)])
@pytest.mark.parametrize("update_step", [1, 4])
# batch: one padded block of LANES problems, or two full blocks and a padded one (LANES lanes here; any count gives
# the same numbers: test_progressive_kernel_gives_the_same_numbers_for_any_lane_count); gram_from: the fold sums by
# Gram passes (1) / iteration by iteration (100) / the default for these N (iteration by iteration)
@pytest.mark.parametrize("batch,gram_from", [((5, 3), 1), ((5, 3), 100), ((2 * numba_kernels.LANES + 5,), None)])
def test_progressive_matches_eager(dtype, case, techniques, channels, update_step, batch, gram_from, monkeypatch):
    monkeypatch.setattr(numba_kernels, "progressive_lanes", lambda *shape: numba_kernels.LANES)
    if gram_from is not None:
        monkeypatch.setattr(numba_kernels, "FOLD_GRAM_FROM", gram_from)
    f, pdf = samples(dtype, batch=batch, iterations=16, techniques=techniques, channels=channels, case=case, seed=3)
    counts = (1,) * techniques
    fast, eager = both(lambda: estimate("progressive", f, pdf, counts, update_step=update_step))
    assert_close(fast, eager, dtype)

    def streamed():
        accumulator = ProgressiveMISAccumulator(counts, update_step=update_step)
        parts = []
        for low, high in ((0, 3), (3, 10), (10, 16)):
            chunk_f = f[..., low:high, :, :] if channels else f[..., low:high, :]
            parts.append(accumulator.update(chunk_f, pdf[..., low:high, :, :]).flatten())
        # alpha itself only where it is unique and the plain/ridge decision no exact tie (random input);
        # duplicates make <A> singular and 1 - g = 0, so the estimate does not depend on alpha there
        alpha = [accumulator.current_alpha().flatten()] if case == "random" else []
        return torch.cat(parts + [accumulator.estimate().flatten()] + alpha)

    fast, eager = both(streamed)
    assert_close(fast, eager, dtype)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("gram_from", [1, 100])
def test_progressive_dimension_rule_matches_eager(dtype, gram_from, monkeypatch):
    """Piecewise-constant techniques proportional on most bins (scripts/progressive_tails.py,
    proportional-on-most): fold solves that drop a pivot the full solve keeps (exactly equal W of two
    samples in one bin) -- the rule's dimension test decides, the same way in both paths."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    from progressive_tails import build_problem, draw, load_problems

    monkeypatch.setattr(numba_kernels, "FOLD_GRAM_FROM", gram_from)
    lab = build_problem(load_problems(["proportional-on-most"])["proportional-on-most"], torch.float64)
    f, pdf = draw(lab, 200, 10, torch.Generator().manual_seed(7))
    f, pdf = f.to(dtype), pdf.to(dtype)
    for update_step in (1, 2):
        fast, eager = both(lambda: estimate("progressive", f, pdf, lab.counts, update_step=update_step))
        assert_close(fast, eager, dtype)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("case", ["random", "huge"])
@pytest.mark.parametrize("gram_from", [1, 100])
def test_progressive_many_techniques_match_eager(dtype, case, gram_from, monkeypatch):
    """N = 9, the fold sums by Gram passes per lane (``gram_from`` 1) and iteration by iteration (100), 2 full
    blocks of LANES and a padded one."""
    monkeypatch.setattr(numba_kernels, "FOLD_GRAM_FROM", gram_from)
    monkeypatch.setattr(numba_kernels, "progressive_lanes", lambda *shape: numba_kernels.LANES)
    f, pdf = samples(dtype, batch=(2 * numba_kernels.LANES + 5,), iterations=16, techniques=9, case=case, seed=5)
    counts = (1,) * 9
    for update_step in (1, 4):
        fast, eager = both(lambda: estimate("progressive", f, pdf, counts, update_step=update_step))
        assert_close(fast, eager, dtype)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("case", ["random", "zero-pdfs", "huge"])
def test_progressive_kernel_gives_the_same_numbers_for_any_lane_count(dtype, case, monkeypatch):
    """Each lane is its own problem: the estimates (whole and streamed in chunks, with the state after) are the
    same numbers with 32, 64 and 128 lanes (:func:`numba_kernels.progressive_lanes` picks one by the shape),
    over full and padded blocks; and the pick is 512 bytes of lanes for small problems, 32 for large ones."""
    assert numba_kernels.progressive_lanes(10, 2, 2, 3, 4) == 128
    assert numba_kernels.progressive_lanes(10, 2, 2, 3, 8) == 64
    assert numba_kernels.progressive_lanes(16, 16, 16, 1, 4) == numba_kernels.LANES
    f, pdf = samples(dtype, batch=(2 * 128 + 37,), iterations=12, techniques=3, channels=3, case=case, seed=11)
    counts = (1, 1, 1)

    def run():
        whole = [estimate("progressive", f, pdf, counts, update_step=step) for step in (1, 2, 4)]
        accumulator = ProgressiveMISAccumulator(counts, update_step=2)
        parts = [accumulator.update(f[:, low:high], pdf[:, low:high]) for low, high in ((0, 5), (5, 12))]
        return whole + parts + [accumulator.estimate(), accumulator.current_alpha()]

    results = {}
    for lanes in (32, 64, 128):
        monkeypatch.setattr(numba_kernels, "progressive_lanes", lambda *shape, count=lanes: count)
        results[lanes] = run()
    for lanes in (64, 128):
        for one, other in zip(results[32], results[lanes]):
            assert torch.equal(one, other), lanes


def test_autograd_bypasses_the_kernels():
    f, pdf = samples(torch.float64, techniques=3)
    f.requires_grad_(True)
    pdf.requires_grad_(True)
    assert not numba_kernels.usable(f, pdf)
    for method in ("direct", "progressive"):
        value = estimate(method, f, pdf, (1, 1, 1)).sum()
        gradient_f, gradient_pdf = torch.autograd.grad(value, (f, pdf))
        assert bool(torch.isfinite(gradient_f).all()) and bool(torch.isfinite(gradient_pdf).all())
        assert float(gradient_f.abs().sum()) > 0


def test_validation_errors_unchanged():
    f, pdf = samples(torch.float64, techniques=3)
    for enabled in (True, False):
        with compiled_kernels(enabled):
            with pytest.raises(ValueError, match="counts"):
                estimate("direct", f, pdf, (1, 1))
            with pytest.raises(ValueError, match="pdf"):
                estimate("direct", f, -pdf, (1, 1, 1))
            with pytest.raises(ValueError, match="regularization"):
                estimate("progressive", f, pdf, (1, 1, 1), regularization=-1.0)


HEURISTICS = [("balance", {}), ("power", {}), ("power", {"beta": 3.0}), ("power", {"beta": 0.5}), ("maximum", {}),
              ("cutoff", {}), ("cutoff", {"alpha": 1.0}), ("cutoff", {"alpha": 0.0})]


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("case", CASES + ["ties", "undrawable"])
@pytest.mark.parametrize("techniques,channels", [(1, None), (2, None), (3, 3), (7, None)])
def test_heuristics_match_eager(dtype, case, techniques, channels):
    f, pdf = samples(dtype, techniques=techniques, channels=channels,
                     case="zero-pdfs" if case in ("ties", "undrawable") else case)
    if case == "ties":  # exact ties of n_k p_k: maximum picks the first, cutoff at alpha = 1 shares
        pdf[..., 1::2, :, :] = pdf[..., 1::2, :, :1].expand_as(pdf[..., 1::2, :, :])
    if case == "undrawable":  # own pdf 0 where f != 0 (an inconsistent sampler): counts with f = 0
        pdf[..., 1, :, :].diagonal(dim1=-2, dim2=-1).zero_()
    counts = (1,) * techniques
    for method, options in HEURISTICS:
        fast, eager = both(lambda: estimate(method, f, pdf, counts, **options))
        assert_close(fast, eager, dtype)
    if case != "undrawable":  # validate=False trusts the input: the same numbers without the value checks
        for method, options in HEURISTICS:
            fast, eager = both(lambda: estimate(method, f, pdf, counts, validate=False, **options))
            assert_close(fast, eager, dtype)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("outlier", ["huge", "subnormal"])
def test_heuristics_mixed_batch_redoes_only_the_problems_that_need_it(dtype, outlier):
    """Balance and power take a problem column by column unless some denominator of it is not a normal
    finite number: in one batch of ordinary problems and problems whose squares overflow (huge) or whose
    sums are subnormal, each problem's estimate equals the one it gets alone, and the eager one."""
    f_plain, pdf_plain = samples(dtype, batch=(6,), techniques=3, channels=3, case="random")
    f_out, pdf_out = samples(dtype, batch=(6,), techniques=3, channels=3, case=outlier, seed=1)
    pick = torch.tensor([0, 1, 0, 0, 1, 1, 0, 1, 0, 1, 0, 1], dtype=torch.bool)  # interleaved problems
    f = torch.empty(12, *f_plain.shape[1:], dtype=dtype)
    pdf = torch.empty(12, *pdf_plain.shape[1:], dtype=dtype)
    f[~pick], pdf[~pick] = f_plain, pdf_plain
    f[pick], pdf[pick] = f_out, pdf_out
    counts = (1, 1, 1)
    for method, options in [("balance", {}), ("power", {})]:
        fast, eager = both(lambda: estimate(method, f, pdf, counts, **options))
        assert_close(fast, eager, dtype)
        with compiled_kernels(True):
            alone_plain = estimate(method, f_plain, pdf_plain, counts, **options)
            alone_out = estimate(method, f_out, pdf_out, counts, **options)
        assert torch.equal(fast[~pick], alone_plain) and torch.equal(fast[pick], alone_out)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_heuristics_other_counts_k1_and_streaming(dtype):
    f, pdf = samples(dtype, batch=(4,), iterations=1, techniques=3, case="zero-pdfs")
    pdf = torch.cat([pdf, pdf[..., :1, :]], -2)  # M = 4 samples: counts (2, 1, 1)
    f = torch.cat([f, f[..., :1]], -1)
    for method, options in HEURISTICS:
        fast, eager = both(lambda: estimate(method, f, pdf, (2, 1, 1), **options))
        assert_close(fast, eager, dtype)
    from mislab.experiments.combine import Combiner
    from mislab.estimators.registry import parse_weighting

    f, pdf = samples(dtype, batch=(6,), iterations=8, techniques=2, channels=3, case="zero-pdfs")
    for method, options in HEURISTICS:
        def streamed():
            combiner = Combiner(parse_weighting(method, options), [1, 1], 8)
            combiner.update(f[:, :3], pdf[:, :3])
            combiner.update(f[:, 3:], pdf[:, 3:])
            return combiner.result()

        fast, eager = both(streamed)
        assert_close(fast, eager, dtype)
        assert_close(fast, estimate(method, f, pdf, [1, 1], **options), dtype)


def test_heuristics_autograd_bypasses_the_kernels():
    f, pdf = samples(torch.float64, techniques=3)
    pdf.requires_grad_(True)
    for method, options in HEURISTICS:
        value = estimate(method, f, pdf, (1, 1, 1), **options).sum()
        (gradient,) = torch.autograd.grad(value, (pdf,))
        assert bool(torch.isfinite(gradient).all())


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_fused_value_checks_same_errors_and_order(dtype):
    """The one-pass value checks (kernels on) raise what the separate checks raise (kernels off), in the same
    order: pdf NaN/Inf, then negative pdf, then f NaN/Inf; a bad f shape after the pdf's value errors."""
    f, pdf = samples(dtype, techniques=3)
    nan_pdf, negative_pdf, nan_f, inf_f = pdf.clone(), pdf.clone(), f.clone(), f.clone()
    nan_pdf[1, 2, 3, 0, 1] = float("nan")
    negative_pdf[0, 0, 0, 2, 2] = -1e-30
    nan_f[4, 1, 2, 1] = float("nan")
    inf_f[0, 0, 0, 0] = -float("inf")
    cases = [((f, nan_pdf), "pdf: contains NaN or Inf"), ((f, negative_pdf), "pdf: contains negative"),
             ((nan_f, pdf), "f: contains NaN or Inf"), ((inf_f, pdf), "f: contains NaN or Inf"),
             ((nan_f, nan_pdf), "pdf: contains NaN or Inf"), ((nan_f, negative_pdf), "pdf: contains negative"),
             ((f[..., :2], nan_pdf), "pdf: contains NaN or Inf"), ((f[..., :2], pdf), "f: shape")]
    for enabled in (True, False):
        with compiled_kernels(enabled):
            for (values, densities), message in cases:
                for method in ("direct", "progressive", "balance"):
                    with pytest.raises(ValueError, match=message):
                        estimate(method, values, densities, (1, 1, 1))
                with pytest.raises(ValueError, match=message):
                    OptimalMISAccumulator((1, 1, 1)).update(values, densities)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_fused_checks_undrawable_samples_follow_the_tensor(dtype):
    """The one-pass checks remember 'every sample drawable' for that very pdf only: an in-place change after
    a check (a sample made undrawable) is seen, and so is another tensor; results equal the eager path."""
    f, pdf = samples(dtype, techniques=3)
    counts = (1, 1, 1)
    for method in ("direct", "progressive", "balance", "power"):
        first = estimate(method, f, pdf, counts)  # all drawable: remembered
        changed = pdf.clone()
        estimate(method, f, changed, counts)
        changed[2, 1, 3].diagonal().zero_()  # in place: own pdfs 0 -> f counts as 0 there
        fast, eager = both(lambda: estimate(method, f, changed, counts))
        assert_close(fast, eager, dtype)
        assert not torch.equal(fast, first)
        zeroed = f.clone()
        zeroed[2, 1, 3] = 0.0
        assert_close(fast, estimate(method, zeroed, changed, counts, validate=False), dtype)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_compile_kernels_compiles_every_kernel(dtype):
    """After compile_kernels(dtype) every kernel (the nogil dispatchers called from Python) has a signature for
    dtype: a timed pass then compiles none (measured before: the undrawable-sample pass compiled inside the
    first timed method, +0.1-0.3 s with a cold numba cache)."""
    numba = pytest.importorskip("numba")
    numba_kernels.compile_kernels(dtype)
    numpy_dtype = numba.float32 if dtype == torch.float32 else numba.float64
    kernels = {name: value for name, value in vars(numba_kernels).items()
               if isinstance(value, numba.core.registry.CPUDispatcher) and value.targetoptions.get("nogil")
               and name != "_pooled_terms_safe"}  # called only from inside compiled kernels (linked there)
    assert len(kernels) >= 6
    for name, kernel in kernels.items():
        assert any(numpy_dtype in (getattr(arg, "dtype", None) for arg in signature) for signature in kernel.signatures), name


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_zero_undrawable_compiled_matches_torch(dtype):
    """The compiled copy (one pass) zeroes exactly the samples whose own technique's pdf is 0, like the torch
    mask; with none undrawable f itself is returned."""
    from mislab.estimators.pooled import zero_undrawable

    f, pdf = samples(dtype, batch=(7, 2), iterations=5, techniques=3, channels=3, case="zero-pdfs", seed=4)
    counts = (1, 1, 1)
    fast, eager = both(lambda: zero_undrawable(f, pdf, counts))
    assert torch.equal(fast, eager)
    own = pdf.diagonal(dim1=-2, dim2=-1)
    assert bool((own == 0).any()) and bool((fast[own == 0] == 0).all())
    assert torch.equal(fast[own > 0], f[own > 0])
    f, pdf = samples(dtype, techniques=3, channels=3)
    assert zero_undrawable(f, pdf, counts) is f


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_undrawable_samples_whose_f_is_already_zero_need_no_copy(dtype):
    """A renderer writes f = 0 where a technique could not draw: the value checks see it and zeroing returns f
    itself (no copy); one undrawable sample with f != 0 (in one channel) still gets its copy zeroed. Both give
    the eager path's numbers."""
    from mislab.estimators.pooled import zero_undrawable
    from mislab.estimators.validate import check_sample_arrays

    f, pdf = samples(dtype, techniques=3, channels=3)
    counts = (1, 1, 1)
    pdf = pdf.clone()
    pdf[1, 2, 3].diagonal().zero_()  # every sample of one iteration undrawable
    pdf[4, 0, 0, 2, 2] = 0.0
    rendered = f.clone()
    rendered[1, 2, 3] = 0.0
    rendered[4, 0, 0, 2] = 0.0
    channels, _, _ = check_sample_arrays(rendered, pdf, counts)
    assert zero_undrawable(channels, pdf, counts) is channels
    assert not numba_kernels.any_undrawable(pdf, counts, rendered)
    assert numba_kernels.any_undrawable(pdf, counts)
    stray = rendered.clone()
    stray[4, 0, 0, 2, 1] = 5.0  # one channel of one undrawable sample
    assert numba_kernels.any_undrawable(pdf, counts, stray)
    # the one-pass checks count the undrawable samples and those of them carrying f, over blocks of problems too
    assert numba_kernels.value_checks(rendered, pdf, counts)[3:] == (4, 0)
    assert numba_kernels.value_checks(stray, pdf, counts)[3:] == (4, 1)
    copies = numba_kernels.VALUE_CHECK_BLOCK // 8  # many blocks of problems, the last one partial
    many_pdf, many_stray = pdf.repeat(copies, *[1] * (pdf.dim() - 1)), stray.repeat(copies, *[1] * (stray.dim() - 1))
    assert numba_kernels.value_checks(many_stray, many_pdf, counts)[3:] == (4 * copies, copies)
    channels, _, _ = check_sample_arrays(stray, pdf, counts)
    zeroed = zero_undrawable(channels, pdf, counts)
    assert zeroed is not channels and torch.equal(zeroed, rendered)
    for method in ("direct", "progressive", "balance", "power"):
        for values in (rendered, stray):
            fast, eager = both(lambda: estimate(method, values, pdf, counts))
            assert_close(fast, eager, dtype)
        assert torch.equal(estimate(method, stray, pdf, counts), estimate(method, rendered, pdf, counts))


def test_remembered_checks_are_per_thread():
    """The fused checks' record ('every sample drawable', 'f is 0 where undrawable') is the calling thread's: the
    estimators of two threads' pixel parts (scripts/bench_vs_mitsuba.py, 2 threads) do not overwrite each
    other's and redo the zeroing pass."""
    import threading

    from mislab.estimators.validate import check_sample_arrays, known_drawable

    f, pdf = samples(torch.float64, techniques=3)
    other_f, other_pdf = samples(torch.float64, techniques=3, seed=1)
    check_sample_arrays(f, pdf, (1, 1, 1))
    seen = []
    worker = threading.Thread(target=lambda: (check_sample_arrays(other_f, other_pdf, (1, 1, 1)),
                                              seen.append((known_drawable(other_pdf, (1, 1, 1)),
                                                           known_drawable(pdf, (1, 1, 1))))))
    worker.start()
    worker.join()
    assert seen == [(True, False)]
    assert known_drawable(pdf, (1, 1, 1)) and not known_drawable(other_pdf, (1, 1, 1))


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_sliced_sum_is_torch_sum(dtype):
    """pooled.sum_second_last (Direct's sum_i alpha_i) gives torch's sum(-2) bit for bit, n = 1..8."""
    from mislab.estimators.pooled import sum_second_last

    generator = torch.Generator().manual_seed(4)
    for size in range(1, 9):
        values = torch.randn(300, 4, size, 3, generator=generator, dtype=dtype) * torch.logspace(
            -6, 6, size * 3, dtype=dtype).reshape(size, 3)
        assert torch.equal(sum_second_last(values), values.sum(-2))


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_compiled_mean_over_iterations_is_torch_mean(dtype):
    """numba_kernels.mean_second_last (Progressive's mean of its per-iteration estimates) against torch's mean(-2)
    to rounding, K = 1..12, C = 1 and 3; K = 0 gives torch's NaN."""
    generator = torch.Generator().manual_seed(5)
    for rows in range(1, 13):
        for channels in (1, 3):
            values = torch.randn(7, 5, rows, channels, generator=generator, dtype=dtype) * 1e3
            expected = values.mean(-2)
            tolerance = rows * torch.finfo(dtype).eps * values.abs().amax(-2)
            assert ((numba_kernels.mean_second_last(values) - expected).abs() <= tolerance).all()
    assert torch.isnan(numba_kernels.mean_second_last(torch.zeros(2, 0, 3, dtype=dtype))).all()


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_progressive_kernel_averages_like_the_mean_of_its_estimates(dtype):
    """The Progressive kernel's own mean over the K iterations (``averaged``: no [*, K, C] estimates) gives the
    numbers of the per-iteration estimates' compiled mean exactly, over several lane blocks (the last one
    padded), and the eager mean to rounding."""
    from mislab.estimators.progressive import _mean_over_iterations, progressive_estimate, progressive_estimates

    f, pdf = samples(dtype, batch=(numba_kernels.LANES + 7, 2), iterations=9, techniques=3, channels=3)
    counts = (1, 1, 1)
    for update_step in (1, 2, 4):
        averaged = progressive_estimate(f, pdf, counts, update_step=update_step)
        estimates = progressive_estimates(f, pdf, counts, update_step=update_step)
        assert averaged.shape == (numba_kernels.LANES + 7, 2, 3)
        assert torch.equal(averaged, _mean_over_iterations(estimates))
        assert_close(averaged, estimates.mean(-2), dtype)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_heuristics_progressive_and_direct_check_values_in_their_kernels_pass(dtype, monkeypatch):
    """Methods with ``checks_values`` make the value checks in their kernel's pass (no pass of their own):
    with the separate pass disabled they still raise the value errors in order, count f as 0 at undrawable
    samples (the eager path's numbers), and Progressive with many techniques (fold sums by Gram passes, not
    checked in the kernel) checks before."""
    f, pdf = samples(dtype, techniques=3, channels=3)
    counts = (1, 1, 1)
    undrawable = pdf.clone()
    undrawable[1, 2, 3].diagonal().zero_()  # own pdfs 0, f != 0 there: counts as 0
    expected = {method: estimate(method, f, undrawable, counts) for method in ("balance", "power", "progressive",
                                                                                "direct")}

    def no_separate_pass(*args, **kwargs):
        raise AssertionError("the separate value-check pass ran")

    monkeypatch.setattr(numba_kernels, "value_checks", no_separate_pass)
    nan_pdf, negative_pdf, nan_f = pdf.clone(), pdf.clone(), f.clone()
    nan_pdf[1, 2, 3, 0, 1] = float("nan")
    negative_pdf[0, 0, 0, 2, 2] = -1e-30
    nan_f[1, 2, 3, 1, 0] = float("inf")  # at an undrawable sample of `undrawable`: still an error
    for method, options in (("balance", {}), ("power", {}), ("power", {"beta": 3.0}), ("maximum", {}),
                            ("cutoff", {}), ("progressive", {"update_step": 2}), ("direct", {})):
        for values, densities, message in ((f, nan_pdf, "pdf: contains NaN or Inf"),
                                           (nan_f, negative_pdf, "pdf: contains negative"),
                                           (nan_f, undrawable, "f: contains NaN or Inf")):
            with pytest.raises(ValueError, match=message):
                estimate(method, values, densities, counts, **options)
        if method in expected and not options:
            assert torch.equal(estimate(method, f, undrawable, counts), expected[method])
    monkeypatch.undo()
    many = samples(dtype, batch=(2,), iterations=3, techniques=numba_kernels.FOLD_GRAM_FROM, channels=1)
    bad_many = many[1].clone()
    bad_many[0, 1, 2, 3] = float("nan")
    with pytest.raises(ValueError, match="pdf: contains NaN or Inf"):
        estimate("progressive", many[0], bad_many, (1,) * numba_kernels.FOLD_GRAM_FROM)


@pytest.mark.parametrize("count", [1, 3, 6, 9])
def test_one_pass_gram_source_gives_the_lower_triangle_of_rows_rows_transposed(count):
    """The generated one-pass Gram (plain Python here, compiled in the kernel) writes ``rows[i] . rows[j]`` for
    ``j <= i`` and nothing above the diagonal; a bad count is refused by name."""
    namespace: dict = {}
    exec(numba_kernels.one_pass_gram_source(count), namespace)
    rows = np.random.default_rng(count).random((count, 13))
    out = np.full((count, count), -1.0)
    namespace["gram"](rows, out)
    expected = rows @ rows.T
    lower = np.tril_indices(count)
    np.testing.assert_allclose(out[lower], expected[lower], rtol=1e-13)
    assert (out[np.triu_indices(count, 1)] == -1.0).all()
    with pytest.raises(ValueError, match="count"):
        numba_kernels.one_pass_gram_source(0)
