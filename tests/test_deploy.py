"""deploy/: the systemd unit passes `systemd-analyze verify`, says what docs/deployment.md
promises, and its command line is one `shipatt run` accepts; the networkd files set the bitrates.

Verification trick: the unit's ExecStart names the installed program (/opt/shipatt/venv/bin/shipatt),
which does not exist on a build machine, and verify rejects a missing executable. The test
verifies a copy whose /opt/shipatt/venv/ is this checkout's venv (whose bin/shipatt does exist),
so everything else in the file is checked as written. Any message from verify fails the test:
verify exits 0 on unknown keys and bad values, it only prints them.
"""
from __future__ import annotations

import os
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from firmware_py.config import default_config
from tools import exitcodes

REPO = Path(__file__).resolve().parents[1]
DEPLOY = REPO / "deploy"
INSTALL_PREFIX = "/opt/shipatt/venv/"
UNITS = sorted(DEPLOY.glob("*.service"))


def parse_unit(path: Path) -> dict[str, dict[str, list[str]]]:
    """systemd's ini flavour: repeated keys accumulate, comments start with # or ;."""
    out: dict[str, dict[str, list[str]]] = {}
    section = None
    for line in path.read_text().splitlines():
        line = line.strip()
        if not line or line[0] in "#;":
            continue
        if line.startswith("["):
            section = out.setdefault(line.strip("[]"), {})
            continue
        key, _, value = line.partition("=")
        section.setdefault(key.strip(), []).append(value.strip())
    return out


def _analyze() -> str:
    exe = shutil.which("systemd-analyze")
    if exe is None:
        if os.environ.get("CI"):
            pytest.fail("systemd-analyze missing in CI: .ci/run installs the Debian package 'systemd'")
        pytest.skip("systemd-analyze not installed (Debian package 'systemd'; .ci/run installs it)")
    return exe


def verify(unit_text: str, tmp_path: Path, name: str) -> subprocess.CompletedProcess:
    venv = str(Path(sys.executable).parent.parent) + "/"
    copy = tmp_path / name
    copy.write_text(unit_text.replace(INSTALL_PREFIX, venv))
    return subprocess.run([_analyze(), "verify", str(copy)], capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("unit", UNITS, ids=lambda p: p.name)
def test_systemd_analyze_verify_passes(unit, tmp_path):
    assert (Path(sys.executable).parent / "shipatt").exists()
    res = verify(unit.read_text(), tmp_path, unit.name)
    assert res.returncode == 0 and not (res.stdout + res.stderr).strip(), res.stdout + res.stderr


def test_verify_would_catch_a_broken_unit(tmp_path):
    text = (DEPLOY / "shipatt.service").read_text()
    res = verify(text.replace("WatchdogSec=5", "WatchdogSec=five").replace("Type=notify", "Type=notfy"),
                 tmp_path, "shipatt.service")
    assert "WatchdogSec" in res.stderr or "sec value" in res.stderr
    assert "service type" in res.stderr


def test_service_unit_promises():
    u = parse_unit(DEPLOY / "shipatt.service")
    svc = {k: v[-1] for k, v in u["Service"].items()}
    assert svc["Type"] == "notify" and svc["WatchdogSec"] == "5" and svc["Restart"] == "on-failure"
    assert svc["ConfigurationDirectory"] == "shipatt" and svc["StateDirectory"] == "shipatt"
    assert svc["DynamicUser"] == "yes" and svc["ProtectSystem"] == "strict" and svc["NoNewPrivileges"] == "yes"
    assert svc["CapabilityBoundingSet"] == "" and svc["AmbientCapabilities"] == ""
    families = svc["RestrictAddressFamilies"].split()
    assert {"AF_CAN", "AF_UNIX", "AF_INET"} <= set(families)
    assert svc["RestartPreventExitStatus"] == str(exitcodes.CONFIG)
    assert "sys-subsystem-net-devices-can0.device" in u["Unit"]["After"][-1]
    # the command line is one `shipatt run` accepts, with its configuration in ConfigurationDirectory
    from tools.run import build_parser
    argv = shlex.split(svc["ExecStart"])
    assert argv[0] == INSTALL_PREFIX + "bin/shipatt" and argv[1] == "run"
    args = build_parser().parse_args(argv[2:])
    assert args.config == "/etc/shipatt/shipatt.toml" and args.bus_wait == float("inf")


def test_networkd_files_set_bitrate_and_bus_off_restart():
    can0 = parse_unit(DEPLOY / "80-can0.network")
    assert can0["Match"]["Name"] == ["can0"]
    assert can0["CAN"]["BitRate"] == ["500K"] and can0["CAN"]["RestartSec"] == ["100ms"]
    assert int(can0["CAN"]["BitRate"][0].rstrip("K")) * 1000 == default_config().bus.bitrate
    can1 = parse_unit(DEPLOY / "80-can1.network")
    assert can1["Match"]["Name"] == ["can1"]
    assert can1["CAN"]["BitRate"] == ["250K"] and can1["CAN"]["RestartSec"] == ["100ms"]


def test_deployment_doc_lists_the_exit_codes_of_tools_exitcodes():
    doc = (REPO / "docs" / "deployment.md").read_text()
    rows = {int(line.split("|")[1]): line.split("|")[2].strip()
            for line in doc.splitlines() if line.startswith("| ") and line.split("|")[1].strip().isdigit()}
    assert rows == exitcodes.DESCRIPTIONS
