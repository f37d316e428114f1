"""The cold-cache probe behind the "compiling kernels (first run only ...)" line of `remnant run`."""

import importlib.util
import sys

from remnant import _jit


def _load(path, name):
    """Execute the module file ``path`` as module ``name`` (a second name: what the next process sees)."""
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def _fresh_module(tmp_path, name):
    src = tmp_path / f"{name}.py"
    src.write_text("from remnant._jit import kernel\n\n\n@kernel\ndef twice(x):\n    return 2.0 * x\n")
    return _load(src, name)


def test_uncached_until_compiled_then_cached(tmp_path):
    mod = _fresh_module(tmp_path, "remnant_probe_kernels")
    if not _jit.CACHE:
        assert _jit.uncached(mod.twice) == []  # caching off: never reported
        return
    assert _jit.uncached(mod.twice) == ["twice"]
    assert mod.twice(1.5) == 3.0  # compiles and writes the cache
    assert _jit.uncached(mod.twice) == []


def test_uncached_after_source_edit(tmp_path):
    mod = _fresh_module(tmp_path, "remnant_probe_kernels2")
    if not _jit.CACHE:
        return
    mod.twice(1.0)
    assert _jit.uncached(mod.twice) == []
    src = tmp_path / "remnant_probe_kernels2.py"
    src.write_text(src.read_text() + "\n# edited\n")  # another size: numba's stamp no longer matches
    again = _load(src, "remnant_probe_kernels2_next")  # what the next process sees
    assert _jit.uncached(again.twice) == ["twice"]


_TWINS = '''from remnant._jit import kernel, parallel_kernel, prange


def _scale_py(x, out):
    for i in prange(x.shape[0]):
        out[i] = 2.0 * x[i]


scale = parallel_kernel(_scale_py)
scale_rows = kernel(_scale_py)
'''


def test_one_source_compiled_twice_keeps_two_cache_entries(tmp_path):
    """The parallel and the serial compilation of one source are cached apart (numba's key has no flags).

    With one shared entry, a later process got whichever flavour was compiled first: the slot loop's
    serial ``_pulse_rows`` ran the parallel ``_pulse`` nested inside its own parallel loop (100x slower
    on 2 threads), or a bank call ran the serial code.
    """
    import numpy as np

    if not _jit.CACHE:
        return
    src = tmp_path / "remnant_probe_twins.py"
    src.write_text(_TWINS)
    x, out = np.arange(4.0), np.zeros(4)
    first = _load(src, "remnant_probe_twins")
    first.scale(x, out)  # compiles and caches the parallel flavour only
    assert out.tolist() == [0.0, 2.0, 4.0, 6.0]
    nxt = _load(src, "remnant_probe_twins_next")  # what the next process sees
    assert _jit.uncached(nxt.scale, nxt.scale_rows) == ["_scale_py"]  # the serial flavour is not cached yet
    nxt.scale_rows(x, out)
    assert not nxt.scale_rows.stats.cache_hits  # compiled, not served the parallel code
    nxt.scale(x, out)
    assert sum(nxt.scale.stats.cache_hits.values()) == 1  # the parallel one still comes from the cache


def test_an_index_written_before_flavours_were_named_is_never_read(tmp_path):
    """An index under the source's own name (as every flavour wrote before) may hold the wrong flavour."""
    import numba
    import numpy as np

    if not _jit.CACHE:
        return
    src = tmp_path / "remnant_probe_old.py"
    src.write_text(_TWINS)
    old = _load(src, "remnant_probe_old")
    stale = numba.njit(cache=True, parallel=True)(old._scale_py)  # the old way: the plain qualname's index
    x, out = np.arange(4.0), np.zeros(4)
    stale(x, out)
    nxt = _load(src, "remnant_probe_old_next")
    nxt.scale_rows(x, out)
    assert out.tolist() == [0.0, 2.0, 4.0, 6.0]
    assert not nxt.scale_rows.stats.cache_hits  # compiled anew, not the stale parallel code
