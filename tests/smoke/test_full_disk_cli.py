"""A full disk: one line and exit 2, the store `failed` with the reason, and resumable once space is back.

The disk is a small tmpfs mounted for the test (root only; skipped elsewhere). Its size is chosen
below the finished store's, so the run fills it after its first checkpoint.
"""

import os
import shutil
import subprocess

import pytest
from click.testing import CliRunner

from remnant.cli import cli
from resume_helpers import ARRAY_TOML, SEED, TARGET, assert_same_store, pointer, root_attrs


def _du_kib(path) -> int:
    return int(subprocess.run(["du", "-sk", path], capture_output=True, text=True, check=True).stdout.split()[0])


@pytest.fixture
def tmpfs(tmp_path):
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("mounting a tmpfs needs root")
    mnt = tmp_path / "mnt"
    mnt.mkdir()

    def mount(kib, remount=False):
        opts = f"{'remount,' if remount else ''}size={kib}k"
        r = subprocess.run(["mount", "-t", "tmpfs", "-o", opts, "tmpfs", str(mnt)], capture_output=True, text=True)
        if r.returncode:
            pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")

    yield mnt, mount
    subprocess.run(["umount", str(mnt)], capture_output=True)


def test_full_disk_one_line_failed_status_and_resume_equals_uninterrupted(tmp_path, tmpfs):
    mnt, mount = tmpfs
    (tmp_path / "array.toml").write_text(ARRAY_TOML)
    args = ["run", str(tmp_path / "array.toml"), "--target", TARGET, "--seed", str(SEED), "--quiet"]
    mount(16384)
    r = CliRunner().invoke(cli, [*args, "--out", str(mnt / "ref.zarr")])
    assert r.exit_code == 0, r.output
    full = _du_kib(mnt / "ref.zarr")  # in tmpfs pages
    ref = str(tmp_path / "ref.zarr")
    shutil.copytree(mnt / "ref.zarr", ref)
    shutil.rmtree(mnt / "ref.zarr")
    store = str(mnt / "s.zarr")
    for kib in (full + 200, full + 150, full + 100, full + 50):  # +reserve; the store fills it after slot 1
        shutil.rmtree(store, ignore_errors=True)
        mount(kib, remount=True)
        r = CliRunner().invoke(cli, [*args, "--out", store])
        if r.exit_code != 0 and pointer(store) is not None:
            break
    else:
        pytest.skip(f"no tmpfs size made the run fail after its first checkpoint (store {full} KiB)")
    assert r.exit_code == 2, r.output
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: the run stopped: [Errno 28]"), r.output
    assert f"remnant resume {store}" in lines[0]
    a = root_attrs(store)
    assert a["status"] == "failed" and "No space left on device" in a["reason"], a
    assert not os.path.exists(store + ".reserve")
    mount(8192, remount=True)  # space is back
    r = CliRunner().invoke(cli, ["resume", store, "--quiet"])
    assert r.exit_code == 0, r.output
    assert_same_store(ref, store)
    assert not os.path.exists(store + ".reserve") and not os.path.exists(store + ".ckpt")
