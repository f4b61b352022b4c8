"""The firmware end to end on a real SocketCAN vcan0: emulated bow and stern devices in,
corrected attitude out, accuracy checked. Runs where vcan0 exists (natively, or inside
tools/vcan-vm); skipped with the reason otherwise."""
import subprocess
import sys

import pytest

from live_e2e import REPO, check_live, live_script


@pytest.mark.socketcan
def test_end_to_end_on_vcan0(tmp_path):
    duration = 30.0
    res = subprocess.run([sys.executable, "-c", live_script("socketcan", "vcan0", tmp_path, duration)],
                         cwd=str(REPO), capture_output=True, text=True, timeout=duration + 120)
    check_live(res, tmp_path, duration, skip_if_starved=True)
