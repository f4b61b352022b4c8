"""Emulator, firmware and listener as separate processes over udp_multicast, inside a private
network namespace (never from the normal namespace: the traffic stays on loopback)."""
import pytest

from drivers.netns import run_in_netns
from live_e2e import REPO, check_live, live_script


@pytest.mark.netns
@pytest.mark.slow
def test_end_to_end_over_udp_multicast_between_processes(tmp_path):
    duration = 30.0
    res = run_in_netns(live_script("udp_multicast", "239.74.163.17", tmp_path, duration),
                       timeout=duration + 90, cwd=str(REPO))
    check_live(res, tmp_path, duration)
    # three processes on one clock over a live bus: the master's age on arrival does not walk
    # (firmware_py/master_age.py; the scheduler's jitter only adds to the lags it takes the floor of)
    assert "age on arrival drifts" not in (tmp_path / "run.err").read_text()
