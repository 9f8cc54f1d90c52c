"""roofopt.atomic: a failed write leaves the old file or folder and no temporary behind."""

import gzip

import numpy as np
import pytest

from roofopt.atomic import (atomic_copytree, atomic_dir, atomic_path, atomic_savez, atomic_write_lines,
                            atomic_write_text)


def test_a_failed_write_keeps_the_old_file(tmp_path):
    path = atomic_write_text(tmp_path / "a.json", "old")
    with pytest.raises(RuntimeError):
        with atomic_dir(tmp_path / "unused"):
            raise RuntimeError("killed")
    with pytest.raises(RuntimeError):
        with atomic_path(path) as tmp:
            tmp.write_text("half")
            raise RuntimeError("killed")
    assert path.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json"]


def test_atomic_dir_replaces_a_folder_whole(tmp_path):
    dst = tmp_path / "ck"
    dst.mkdir()
    (dst / "stale.txt").write_text("from before")
    with pytest.raises(RuntimeError):
        with atomic_dir(dst) as tmp:
            (tmp / "half.txt").write_text("half")
            raise RuntimeError("killed")
    assert [p.name for p in dst.iterdir()] == ["stale.txt"]
    with atomic_dir(dst, durable=True) as tmp:
        (tmp / "new.txt").write_text("new")
    assert [p.name for p in dst.iterdir()] == ["new.txt"]
    copy = atomic_copytree(dst, tmp_path / "copy")
    assert (copy / "new.txt").read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ck", "copy"]


def test_gzip_lines_are_deterministic_and_npz_round_trips(tmp_path):
    a = atomic_write_lines(tmp_path / "a.txt.gz", ["x", "y"])
    b = atomic_write_lines(tmp_path / "b.txt.gz", ["x", "y"])
    assert a.read_bytes() == b.read_bytes()          # no name or time in the gzip header
    assert gzip.decompress(a.read_bytes()) == b"x\ny\n"
    assert atomic_write_lines(tmp_path / "c.txt", ["z"]).read_text() == "z\n"
    z = np.load(atomic_savez(tmp_path / "m.npz", q=np.arange(3)))
    np.testing.assert_array_equal(z["q"], np.arange(3))
