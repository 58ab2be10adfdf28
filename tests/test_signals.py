"""SIGTERM / Ctrl-C during a run: no output appears, no temporary is left, existing files stay."""

from __future__ import annotations

import hashlib
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import SAMPLES


def _digest(d: Path) -> dict:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(d.iterdir())}


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_mid_run_discards_the_whole_output_set(tmp_path, sig):
    if not (SAMPLES / "flight.mcap").exists():
        pytest.skip("samples/ not generated")
    out = tmp_path / "out"
    out.mkdir()
    (out / "riskmap.tif").write_bytes(b"an earlier good map")
    (out / "depth.mcap").write_bytes(b"an earlier depth log")
    before = _digest(out)
    exe = Path(sys.executable).parent / "uavnav"
    proc = subprocess.Popen([str(exe), "build-riskmap", str(SAMPLES / "flight.mcap"), "--dem",
                             str(SAMPLES / "dem.tif"), "--geoid-offset", "-32", "-o", str(out)],
                            stderr=subprocess.PIPE, text=True)
    # wait until the run is writing (its temporaries exist), then interrupt it
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not any(".tmp" in p.name for p in out.iterdir()):
        if proc.poll() is not None:
            pytest.fail(f"the run ended before it could be interrupted: {proc.stderr.read()}")
        time.sleep(0.05)
    assert any(".tmp" in p.name for p in out.iterdir()), "the run never started writing"
    proc.send_signal(sig)
    err = proc.communicate(timeout=60)[1]
    assert proc.returncode == 128 + sig, err
    assert err.strip().splitlines()[-1].startswith("Error: interrupted by " + signal.Signals(sig).name)
    assert _digest(out) == before  # the old outputs, byte for byte, and nothing else
