"""Atomic writes: the target appears whole or not at all."""
import json
import os

import numpy as np
import pytest

from taichi_thorax.io.atomic import (atomic_path, atomic_write_bytes, atomic_write_json, atomic_write_npy,
                                     atomic_write_npz, atomic_write_text)


def _no_temps(folder):
    return [p.name for p in folder.iterdir() if ".tmp" in p.name] == []


def test_bytes_text_json_numpy(tmp_path):
    atomic_write_bytes(tmp_path / "a.bin", b"\x00\x01")
    assert (tmp_path / "a.bin").read_bytes() == b"\x00\x01"
    atomic_write_text(tmp_path / "sub" / "b.txt", "héllo")  # parent folders are made
    assert (tmp_path / "sub" / "b.txt").read_text(encoding="utf-8") == "héllo"
    atomic_write_json(tmp_path / "c.json", {"a": np.arange(3), "b": np.float32(1.5), "c": (1, 2)})
    assert json.loads((tmp_path / "c.json").read_text()) == {"a": [0, 1, 2], "b": 1.5, "c": [1, 2]}
    atomic_write_npy(tmp_path / "d.npy", np.eye(2))
    assert np.array_equal(np.load(tmp_path / "d.npy"), np.eye(2))
    atomic_write_npz(tmp_path / "e.npz", x=np.arange(4), y=np.ones(2))
    with np.load(tmp_path / "e.npz") as z:
        assert np.array_equal(z["x"], np.arange(4))
    assert _no_temps(tmp_path)
    mode = os.stat(tmp_path / "a.bin").st_mode & 0o777
    assert mode & 0o044  # not the 0600 of mkstemp (umask permitting)


def test_replace_is_whole(tmp_path):
    p = tmp_path / "x.txt"
    atomic_write_text(p, "old")
    atomic_write_text(p, "new")
    assert p.read_text() == "new"
    assert _no_temps(tmp_path)


def test_atomic_path_keeps_suffix_and_cleans_up(tmp_path):
    p = tmp_path / "m.vtu"
    with atomic_path(p) as tmp:
        assert tmp.suffix == ".vtu" and tmp.parent == tmp_path and not tmp.exists()
        tmp.write_text("data")
    assert p.read_text() == "data"
    atomic_write_text(p, "keep")
    with pytest.raises(RuntimeError):
        with atomic_path(p) as tmp:
            tmp.write_text("half")
            raise RuntimeError("writer failed")
    assert p.read_text() == "keep" and _no_temps(tmp_path)
    with pytest.raises(FileNotFoundError, match="did not create"):
        with atomic_path(tmp_path / "never.txt"):
            pass
    assert not (tmp_path / "never.txt").exists() and _no_temps(tmp_path)


def test_json_refuses_nan(tmp_path):
    with pytest.raises(ValueError):
        atomic_write_json(tmp_path / "n.json", {"a": float("nan")})
    assert not (tmp_path / "n.json").exists() and _no_temps(tmp_path)
