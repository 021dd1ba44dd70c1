"""nerfpose.atomic: directories replaced whole or not at all."""

import pytest

from nerfpose.atomic import atomic_dir, replace_dir


def test_replace_dir_swaps_whole_and_leaves_nothing_aside(tmp_path):
    old, new = tmp_path / "seq", tmp_path / "work"
    old.mkdir()
    (old / "stale.txt").write_text("old")
    new.mkdir()
    (new / "rgb.png").write_text("new")
    replace_dir(new, old)
    assert sorted(p.name for p in old.iterdir()) == ["rgb.png"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["seq"]  # no .old- or source left
    fresh = tmp_path / "fresh"
    (tmp_path / "w2").mkdir()
    replace_dir(tmp_path / "w2", fresh)
    assert fresh.is_dir() and not (tmp_path / "w2").exists()


def test_atomic_dir_keeps_the_old_directory_when_the_body_fails(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("1")
    with pytest.raises(RuntimeError), atomic_dir(out) as tmp:
        (tmp / "half.txt").write_text("x")
        raise RuntimeError("boom")
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    with atomic_dir(out) as tmp:
        (tmp / "done.txt").write_text("y")
    assert sorted(p.name for p in out.iterdir()) == ["done.txt"]
