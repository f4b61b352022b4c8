"""The loop's counters and the figures the host hands in: what DIAG reports
(firmware_py/diagnostics.py) and what tests and benchmarks read after a run."""
from __future__ import annotations

from dataclasses import dataclass, field

from .frames import Reject


@dataclass
class LoopHealth:
    """Figures the host measures and hands in (the firmware has no clock of its own)."""
    overruns: int = 0
    late_ticks: int = 0
    loop_load: float = 0.0          # fraction of one core over the last second
    max_tick_time: float = 0.0      # s, longest processing burst over the last second
    # bus health (from the host's CAN port; cumulative)
    bus_error_frames: int = 0
    bus_off_events: int = 0
    bus_recoveries: int = 0
    tx_full: int = 0
    tx_errors: int = 0
    bus_state: str = "active"


@dataclass
class FirmwareStats:
    frames: int = 0
    imu_samples: int = 0
    master_sets: int = 0
    outputs: int = 0
    late_outputs: int = 0       # outputs whose time of validity was held back (processing lag)
    updates: int = 0
    rejected_updates: int = 0
    imu_gaps: int = 0
    imu_saturated: int = 0
    master_invalid: int = 0
    coasting_entries: int = 0
    resets: int = 0
    realignments: int = 0       # alignment restarted from the master (long IMU gap, time base jump)
    internal_errors: int = 0    # exceptions caught inside the loop (must stay 0; never raised)
    bus_events: int = 0         # bus faults reported by the host (error frames, bus-off, tx full)
    frame_errors: dict[Reject, int] = field(default_factory=lambda: {r: 0 for r in Reject})
