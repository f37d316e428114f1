"""The cold-cache probe behind the "compiling kernels (first run only ...)" line of `remnant run`."""

import importlib.util
import sys

from remnant import _jit


def _fresh_module(tmp_path, name):
    src = tmp_path / f"{name}.py"
    src.write_text("from remnant._jit import kernel\n\n\n@kernel\ndef twice(x):\n    return 2.0 * x\n")
    spec = importlib.util.spec_from_file_location(name, src)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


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
    spec = importlib.util.spec_from_file_location("remnant_probe_kernels2", src)
    again = importlib.util.module_from_spec(spec)  # what the next process sees
    spec.loader.exec_module(again)
    assert _jit.uncached(again.twice) == ["twice"]
