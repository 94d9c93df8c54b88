"""mislab.numba_cache: a cached kernel that inlines another module's compiled code is recompiled after an edit of
that module alone (numba keys its cache on the function's own file only)."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from mislab import numba_cache

pytest.importorskip("numba")

DEPENDENCY = """
from numba import njit

@njit(cache=True, inline="always")
def constant():
    return {value}
"""

DEPENDENT = """
from numba import njit
{guard}
from toy.dependency import constant

@njit(cache=True)
def kernel():
    return constant() + 0.5
"""

GUARD = """
from mislab import numba_cache
import toy.dependency
numba_cache.refresh_dependent_cache(__file__, [toy.dependency.__file__])
"""


def _run(root: Path) -> float:
    code = "import toy.dependent as d; print(d.kernel())"
    result = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True, check=True,
                            env={"PYTHONPATH": f"{root}:{Path(numba_cache.__file__).parents[1]}", "PATH": "/usr/bin:/bin"})
    return float(result.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("guarded", [False, True])
def test_an_edit_of_an_inlined_dependency_recompiles_the_dependent_kernel(tmp_path, guarded):
    package = tmp_path / "toy"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "dependency.py").write_text(DEPENDENCY.format(value=1.0))
    (package / "dependent.py").write_text(DEPENDENT.format(guard=GUARD if guarded else ""))
    assert _run(tmp_path) == 1.5
    assert _run(tmp_path) == 1.5  # from the cache
    assert list((package / "__pycache__").glob("dependent.*.nbi"))
    (package / "dependency.py").write_text(DEPENDENCY.format(value=2.0))
    if guarded:
        assert _run(tmp_path) == 2.5
        assert _run(tmp_path) == 2.5  # cached again, with the stamp of the edited dependency
    else:  # numba alone: the stale kernel (why the guard exists; fails if numba starts tracking dependencies)
        assert _run(tmp_path) == 1.5


def test_stamp_depends_on_the_contents(tmp_path):
    first, second = tmp_path / "a.py", tmp_path / "b.py"
    first.write_text("x = 1\n")
    second.write_text("y = 2\n")
    stamp = numba_cache.dependency_stamp([first, second])
    assert stamp == numba_cache.dependency_stamp([first, second])
    second.write_text("y = 3\n")
    assert stamp != numba_cache.dependency_stamp([first, second])
    # no cache directory: nothing to remove, no error
    assert numba_cache.refresh_dependent_cache(tmp_path / "c.py", [first]) is False
