"""Checked data: a lost chunk, a cut chunk and a flipped bit are each found and named."""

import os

import numpy as np
import pytest
import zarr

from remnant.io.integrity import StoreDamagedError, checksum_codec, manifest, verify


def _store(tmp_path):
    from zarr.codecs import BloscCodec

    root = str(tmp_path / "s.zarr")
    g = zarr.open_group(root, mode="w", zarr_format=3)
    comp = (BloscCodec(cname="zstd", clevel=3, shuffle="shuffle"), checksum_codec())
    a = g.create_array("error", shape=(64, 3), chunks=(8, 3), dtype="float64", fill_value=np.nan, compressors=comp)
    a[:] = np.arange(192.0).reshape(64, 3)
    e = g.create_group("ck").create_array("depth", shape=(10,), chunks=(5,), dtype="int64", fill_value=0,
                                          compressors=comp)
    e[:] = np.arange(1, 11)
    return root


def _first_chunk(root, array):
    folder = os.path.join(root, array, "c")
    for d, _, files in os.walk(folder):
        if files:
            return os.path.join(d, sorted(files)[0])
    raise AssertionError("no chunk")


def test_intact_store_verifies(tmp_path):
    root = _store(tmp_path)
    m = manifest(root)
    assert set(m["arrays"]) == {"error", "ck/depth"} and len(m["arrays"]["error"]) == 8
    assert verify(root, m) == []
    assert set(manifest(root, skip=("ck",))["arrays"]) == {"error"}
    assert set(manifest(root, under="ck")["arrays"]) == {"ck/depth"}


def test_lost_chunk_is_named(tmp_path):
    root = _store(tmp_path)
    m = manifest(root)
    os.remove(_first_chunk(root, "ck/depth"))
    assert np.asarray(zarr.open_array(root + "/ck/depth"))[0] == 0  # zarr alone reads the fill value
    damage = verify(root, m)
    assert [d.array for d in damage] == ["ck/depth"] and "lost" in damage[0].problem


@pytest.mark.parametrize("how", ["truncate", "flip"])
def test_cut_or_flipped_chunk_is_named(tmp_path, how):
    root = _store(tmp_path)
    m = manifest(root)
    p = _first_chunk(root, "error")
    b = bytearray(open(p, "rb").read())
    if how == "truncate":
        b = b[: len(b) // 2]
    else:
        b[len(b) // 2] ^= 0x10
    open(p, "wb").write(bytes(b))
    damage = verify(root, m)
    assert [d.array for d in damage] == ["error"] and "cannot be read back" in damage[0].problem


def test_altered_manifest_and_missing_array(tmp_path):
    root = _store(tmp_path)
    m = manifest(root)
    bad = {"arrays": dict(m["arrays"], extra=["c/0"]), "digest": m["digest"]}
    assert any(d.array == "(manifest)" for d in verify(root, bad, read=False))
    m2 = dict(m)
    m2["arrays"] = dict(m["arrays"], gone=["c/0"])
    from remnant.io.integrity import manifest_digest

    m2["digest"] = manifest_digest(m2["arrays"])
    assert [str(d) for d in verify(root, m2, read=False)] == ["gone: the array is missing"]


def test_error_names_the_damage():
    from remnant.io.integrity import Damage

    exc = StoreDamagedError("r.zarr", [Damage("engine/depth", "1 chunk file(s) lost (first: c/0)")],
                            hint="resume with --force from the last good checkpoint")
    assert isinstance(exc, ValueError)
    assert str(exc) == ("run store r.zarr is damaged: engine/depth: 1 chunk file(s) lost (first: c/0); "
                        "resume with --force from the last good checkpoint")
