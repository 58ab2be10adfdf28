"""A damaged log loses only what the damage covers: reading resumes after it (issue 15, part 5)."""

from __future__ import annotations

import pytest
from conftest import SAMPLES

from uavnav.io.flightlog import open_log


@pytest.fixture
def log_bytes():
    if not (SAMPLES / "flight.mcap").exists():
        pytest.skip("samples/ not generated")
    return (SAMPLES / "flight.mcap").read_bytes()


def _count(path):
    with open_log(path) as log:
        inv = log.inventory()
        return inv, {t.topic: t.count for t in inv.topics}


def test_chunks_after_the_damage_are_recovered_from_the_summary_index(log_bytes, tmp_path):
    full, counts_full = _count(SAMPLES / "flight.mcap")
    assert not full.damage
    bad = bytearray(log_bytes)
    s = len(bad) // 4  # inside the first of the samples' chunks
    bad[s:s + 65536] = bytes(65536)
    p = tmp_path / "damaged.mcap"
    p.write_bytes(bytes(bad))
    inv, counts = _count(p)
    (d,) = inv.damage
    assert d.after > 0 and d.bad_chunks == 1
    # what is reported lost is exactly what is missing
    assert d.lost == full.messages - inv.messages
    assert 0 < inv.messages < full.messages
    assert 0 < counts["/camera/image_raw"] < counts_full["/camera/image_raw"]
    assert "after it" in str(d) and f"{d.lost} of {full.messages} messages lost" in str(d)


def test_a_truncated_log_keeps_what_precedes_the_break(log_bytes, tmp_path):
    p = tmp_path / "cut.mcap"
    p.write_bytes(log_bytes[: int(len(log_bytes) * 0.7)])  # no summary: nothing to resume from
    inv, _ = _count(p)
    (d,) = inv.damage
    assert d.after == 0 and d.lost is None and inv.messages > 0
