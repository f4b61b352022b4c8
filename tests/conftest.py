"""Shared fixtures and marker handling for the drivers tests (keep small)."""
from __future__ import annotations

import itertools
import os

import pytest

from drivers import netns

VCAN = "vcan0"
_channel_ids = itertools.count()


def vcan_missing_reason(name: str = VCAN) -> str | None:
    if not os.path.exists(f"/sys/class/net/{name}"):
        return (f"SocketCAN interface {name} is absent (this kernel has no vcan; run under "
                f"tools/vcan-vm or 'ip link add dev {name} type vcan && ip link set up {name}')")
    return None


def pytest_runtest_setup(item: pytest.Item) -> None:
    if item.get_closest_marker("interpreted_only") is not None:
        import firmware_py

        if firmware_py.compiled():
            pytest.skip("patches firmware internals, which the compiled build binds at compile time")
    if item.get_closest_marker("socketcan") is not None:
        reason = vcan_missing_reason()
        if reason:
            pytest.skip(reason)
    if item.get_closest_marker("netns") is not None:
        reason = netns.netns_unavailable_reason()
        if reason:
            pytest.skip(f"private network namespace unavailable: {reason}")


@pytest.fixture
def virtual_channel() -> str:
    """A virtual-bus channel name no other test uses (python-can channels are process-global)."""
    return f"pytest-vbus-{os.getpid()}-{next(_channel_ids)}"
