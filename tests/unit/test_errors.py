"""The project's errors: input errors are one line and exit 2; anything else is a bug with its traceback."""

import subprocess
import sys

import pytest

from remnant import cli as cli_module
from remnant.errors import InputError, InputTypeError, RemnantError, StoreError


def test_hierarchy_keeps_callers_working():
    assert issubclass(InputError, ValueError) and issubclass(InputError, RemnantError)
    assert issubclass(InputTypeError, TypeError) and issubclass(InputTypeError, ValueError)
    assert issubclass(StoreError, InputError)


def test_library_raises_project_errors():
    from remnant.mirror.zernike import parse_modes
    from remnant.preisach import theory

    with pytest.raises(InputError):
        parse_modes("Z4=nan")
    with pytest.raises(InputTypeError):
        theory.sector_bounds("not a material")


def test_no_library_module_raises_a_bare_value_or_type_error():
    """User errors are the project's types, so the CLI never has to guess from a plain ValueError."""
    import ast
    import pathlib

    import remnant

    bare = []
    for path in pathlib.Path(remnant.__file__).parent.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Raise) and isinstance(node.exc, ast.Call):
                name = getattr(node.exc.func, "id", "")
                if name in ("ValueError", "TypeError"):
                    bare.append(f"{path.name}:{node.lineno}")
    assert not bare, bare


def test_identify_bad_loop_is_an_input_error(tmp_path):
    from remnant.preisach.identify import identify

    bad = tmp_path / "bad.csv"
    bad.write_text("voltage_V,displacement_nm\n0,1\nx,2\n")
    with pytest.raises(InputError, match="is not a number"):
        identify([str(bad), str(bad)])


def _main(monkeypatch, capsys, exc):
    def boom(*a, **k):
        raise exc

    monkeypatch.setattr("remnant.mirror.arrayfile.load_array", boom)
    with pytest.raises(SystemExit) as e:
        cli_module.main(["run", "--no-store", "--quiet"])
    return e.value.code, capsys.readouterr().err


def test_input_error_is_one_line_exit_2(monkeypatch, capsys):
    code, err = _main(monkeypatch, capsys, InputError("array file x.toml: geometry.nx must be > 0"))
    assert code == 2 and err.strip() == "Error: array file x.toml: geometry.nx must be > 0"


def test_os_error_is_one_line_exit_2(monkeypatch, capsys):
    code, err = _main(monkeypatch, capsys, FileNotFoundError("no such file: x.toml"))
    assert code == 2 and err.strip().count("\n") == 0 and "no such file" in err


def test_a_plain_value_error_is_a_bug_with_its_traceback(monkeypatch, capsys):
    code, err = _main(monkeypatch, capsys, ValueError("operands could not be broadcast together"))
    assert code == 3
    assert "Traceback" in err and "operands could not be broadcast" in err and "bug in remnant" in err


def test_bad_array_file_from_a_subprocess_is_one_line(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("name = 'x'\n[geometry]\nnx = -1\n")
    r = subprocess.run([sys.executable, "-m", "remnant.cli", "run", str(bad), "--no-store", "--quiet"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0 and r.stderr.startswith("Error: "), r.stderr
