"""`rewag_ros.base.jit.compiled`: numba loops cached on disk, compiled per process otherwise."""

import numpy as np

from rewag_ros.base.jit import compiled

SOURCE = '''
def total(x):
    s = 0.0
    for v in x:
        s += v
    return s
'''


def test_a_loop_numba_cannot_cache_is_compiled_all_the_same():
    """A function with no source file (numba refuses its cache) still compiles and runs."""
    ns = {}
    exec(SOURCE, ns)                               # noqa: S102 - no file: no cache locator
    fn = compiled(ns['total'])
    assert type(fn._cache).__name__ == 'NullCache'   # numba's dispatcher without a disk cache
    assert fn(np.arange(5.0)) == 10.0
    assert compiled(ns['total'], fastmath=True)(np.arange(5.0)) == 10.0


def test_a_module_loop_is_cached():
    """A module-level function gets numba's disk cache."""
    from rewag_ros.maps import locate_kernel
    fn = compiled(locate_kernel._locate)
    assert type(fn._cache).__name__ == 'FunctionCache'
