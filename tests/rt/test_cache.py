"""The disk cache: keys that change with what a result depends on, whole files or none, and a cache that cannot be
read or written is only a cache miss."""

from __future__ import annotations

import os

import numpy as np
import pytest

from rt_pipeline.rt import cache


@pytest.fixture
def folder(tmp_path, monkeypatch):
    monkeypatch.setenv(cache.CACHE_ENV, str(tmp_path / "c"))
    return tmp_path / "c"


def test_a_key_changes_with_every_part_and_with_nothing_else() -> None:
    a = cache.key("plan", {"x": 1.0}, "abc")
    assert a == cache.key("plan", {"x": 1.0}, "abc") and len(a) == 32
    assert len({a, cache.key("plan", {"x": 1.0000001}, "abc"), cache.key("plan", {"x": 1.0}, "abd"),
                cache.key("texture", {"x": 1.0}, "abc")}) == 4


def test_values_come_back_as_they_were_written_and_no_temporary_file_is_left(folder) -> None:
    array = np.arange(12, dtype=np.uint8).reshape(3, 4)
    cache.write_pickle("texture", "k1", array)
    cache.write_json("kc", "k2", {"K_c": [[1.0, 0.0], [0.0, 1.0]]})
    np.testing.assert_array_equal(cache.read_pickle("texture", "k1"), array)
    assert cache.read_json("kc", "k2") == {"K_c": [[1.0, 0.0], [0.0, 1.0]]}
    assert sorted(p.name for p in folder.rglob("*") if p.is_file()) == ["k1.pickle", "k2.json"]
    assert cache.read_pickle("texture", "missing") is None and cache.read_json("kc", "missing") is None


def test_a_damaged_file_is_a_miss(folder) -> None:
    cache.write_pickle("plan", "k", {"a": 1})
    (folder / "plan" / "k.pickle").write_bytes(b"\x80\x05not a pickle")
    (folder / "kc").mkdir()
    (folder / "kc" / "k.json").write_text("{half")
    assert cache.read_pickle("plan", "k") is None and cache.read_json("kc", "k") is None


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into a read-only folder")
def test_an_unwritable_cache_is_no_error(folder) -> None:
    folder.mkdir()
    folder.chmod(0o500)
    try:
        cache.write_pickle("plan", "k", [1, 2])  # nothing raised, nothing kept
        assert cache.read_pickle("plan", "k") is None
    finally:
        folder.chmod(0o700)


def test_a_cache_path_that_is_a_file_is_no_error(folder) -> None:
    folder.parent.mkdir(exist_ok=True)
    folder.write_text("not a folder")  # the cache root is a file: every write fails, quietly
    cache.write_json("kc", "k", {"a": 1})
    assert cache.read_json("kc", "k") is None
