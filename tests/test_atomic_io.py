"""Atomic writes: the target holds the old file or the whole new one, never a part, and no
temporary is left behind (a write that fails half way is the hand-made case)."""

import pytest

from mirrorbench.atomic_io import TMP_MARK, atomic_write, atomic_write_text, temporary_name


def test_a_failing_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    target = tmp_path / "runs.csv"
    atomic_write_text(target, "old\n")

    def half(p):
        p.write_text("ne")  # half a file, then the writer dies
        raise RuntimeError("killed")

    with pytest.raises(RuntimeError, match="killed"):
        atomic_write(target, half)
    assert target.read_text() == "old\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["runs.csv"]


def test_a_write_replaces_the_whole_file(tmp_path):
    target = tmp_path / "a.txt"
    atomic_write_text(target, "x" * 1000)
    assert atomic_write_text(target, "new") == target and target.read_text() == "new"
    assert [p.name for p in tmp_path.iterdir()] == ["a.txt"]


def test_temporaries_are_distinct_and_next_to_the_target(tmp_path):
    names = {temporary_name(tmp_path / "f.parquet") for _ in range(1000)}
    assert len(names) == 1000
    assert all(n.parent == tmp_path and n.name.startswith("f.parquet" + TMP_MARK) for n in names)
