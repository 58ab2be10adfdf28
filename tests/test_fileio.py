"""Outputs as one all-or-nothing set (uavnav.fileio)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from uavnav.errors import InputError
from uavnav.fileio import OutputSet, atomic_open, atomic_path


def test_a_set_appears_together_or_not_at_all(tmp_path):
    a, b = tmp_path / "a.txt", tmp_path / "b.txt"
    a.write_text("old a")
    with pytest.raises(RuntimeError), OutputSet():
        with atomic_open(a) as fh:
            fh.write("new a")
        assert a.read_text() == "old a"  # not renamed before the set commits
        with atomic_open(b) as fh:
            fh.write("new b")
        raise RuntimeError("the third output failed")
    assert a.read_text() == "old a" and not b.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]  # no temporary left
    with OutputSet():
        with atomic_open(a) as fh:
            fh.write("new a")
        with atomic_open(b) as fh:
            fh.write("new b")
    assert a.read_text() == "new a" and b.read_text() == "new b"


def test_an_output_equal_to_an_input_is_refused(tmp_path):
    dem = tmp_path / "dem.tif"
    dem.write_bytes(b"raster")
    link = tmp_path / "link.tif"
    link.symlink_to(dem)
    for target in (dem, link, tmp_path / "." / "dem.tif"):
        with pytest.raises(InputError, match="overwrite the input"), OutputSet(inputs=[dem]):
            with atomic_path(target):
                pass
    assert dem.read_bytes() == b"raster"


def test_directories_made_by_a_failed_set_are_removed(tmp_path):
    out = tmp_path / "new" / "deeper" / "x.txt"
    with pytest.raises(KeyboardInterrupt), OutputSet():
        with atomic_open(out) as fh:
            fh.write("x")
        raise KeyboardInterrupt
    assert list(tmp_path.iterdir()) == []


def test_stale_temporaries_of_dead_runs_are_removed(tmp_path):
    target = tmp_path / "riskmap.tif"
    # a run killed with SIGKILL leaves its temporary behind
    code = ("import os, sys; from uavnav.fileio import atomic_path\n"
            "with atomic_path(sys.argv[1]) as t:\n"
            "    open(t, 'wb').write(b'x' * 1000); os.kill(os.getpid(), 9)\n")
    subprocess.run([sys.executable, "-c", code, str(target)], check=False)
    left = [p for p in tmp_path.iterdir() if p.name != "riskmap.tif"]
    assert len(left) == 1 and ".tmp" in left[0].name
    # a live run's temporary (this process's parent, say) is not touched
    live = tmp_path / f".riskmap.uavnav{os.getppid()}.abcd.tmp.tif"
    live.write_bytes(b"in progress")
    with atomic_open(target, "wb") as fh:
        fh.write(b"new")
    assert target.read_bytes() == b"new"
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["riskmap.tif", live.name])


def test_error_messages_name_the_users_path_not_the_temporary():
    from uavnav.cli.options import user_paths

    assert user_paths("/o/.riskmap.uavnav4242.k3j_9x.tmp.tif: No space left on device") == \
        "/o/riskmap.tif: No space left on device"
    assert user_paths("/o/.local.uavnav7.ab.tmp.geojson: denied") == "/o/local.geojson: denied"
    assert user_paths("/o/plain.tif: gone") == "/o/plain.tif: gone"
