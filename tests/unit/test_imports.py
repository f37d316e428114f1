"""Every module imports first, in a fresh interpreter: no import cycle hides behind an import order."""

import os
import pkgutil
import subprocess
import sys

import pytest

import remnant

MODULES = sorted(m.name for m in pkgutil.walk_packages(remnant.__path__, "remnant.")
                 if not m.name.endswith("__main__"))  # importing __main__ runs the CLI


def test_modules_found():
    assert {"remnant.preisach.bank", "remnant.preisach.theory", "remnant.cli", "remnant.errors"} <= set(MODULES)


@pytest.mark.parametrize("chunk", range(4))
def test_each_module_imports_first_in_a_fresh_interpreter(chunk):
    # one interpreter per module (a module imported first is what exposes a cycle); four test
    # cases of a quarter of the modules each keep the output readable
    src = os.path.dirname(os.path.dirname(remnant.__file__))
    env = dict(os.environ, PYTHONPATH=src, MPLBACKEND="Agg")
    failed = []
    for name in MODULES[chunk::4]:
        r = subprocess.run([sys.executable, "-c", f"import {name}"], env=env, capture_output=True, text=True)
        if r.returncode:
            failed.append(f"{name}: {r.stderr.strip().splitlines()[-1]}")
    assert not failed, "\n".join(failed)


def test_no_lazy_import_cycle_in_preisach():
    """bank -> material -> sectors; theory -> bank, material, sectors; material imports no theory."""
    import ast
    import inspect

    from remnant.preisach import material

    tree = ast.parse(inspect.getsource(material))
    names = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
    assert "theory" not in names and "bank" not in names, names


def test_package_exports_what_the_examples_use():
    from remnant.io.record import ZarrRecorder
    from remnant.mirror.arrayfile import load_array
    from remnant.preisach.identify import identify
    from remnant.shaping import resume_run, shape

    assert (remnant.shape, remnant.resume_run, remnant.load_array, remnant.identify, remnant.ZarrRecorder) == (
        shape, resume_run, load_array, identify, ZarrRecorder)
    assert {"shape", "load_array", "identify"} <= set(remnant.__all__) <= set(dir(remnant))
    with pytest.raises(AttributeError):
        remnant.no_such_name  # noqa: B018


def test_version_comes_from_package_metadata():
    import tomllib
    from importlib import metadata

    try:
        installed = metadata.version("remnant")
    except metadata.PackageNotFoundError:
        installed = "0+unknown"
    assert remnant.__version__ == installed
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    with open(os.path.join(root, "pyproject.toml"), "rb") as f:
        declared = tomllib.load(f)["project"]["version"]
    assert installed in (declared, "0+unknown")
    with open(remnant.__file__) as f:
        assert declared not in f.read()  # written once, in pyproject.toml
