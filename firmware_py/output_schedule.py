"""When outputs are due: IMU-driven attitude sets on the output grid, the tick's fallback, and the
low-rate accuracy and diagnostics grids (all in the caller's time; no clock here)."""
from __future__ import annotations


def next_on_grid(t: int, period: int) -> int:
    """First grid point k*period strictly after t."""
    return t - t % period + period


class OutputScheduler:
    # the tick sends an output set itself only after three output periods without one: one lost
    # IMU sample must not produce an extra, invalid output set
    FALLBACK_PERIODS = 3

    def __init__(self, output_period_us: int, accuracy_period_us: int, diag_period_us: int):
        self.output_period_us = output_period_us
        self.accuracy_period_us = accuracy_period_us
        self.diag_period_us = diag_period_us
        self.next_output_tov: int | None = None
        self.last_output_us: int | None = None
        self.next_accuracy_us = 0
        self.next_diag_us = 0

    def imu_due(self, tov_us: int) -> bool:
        """A sample with this time of validity drives an output set (then the next grid point
        after it is the next one due: no burst of catch-up outputs after a gap)."""
        if self.next_output_tov is None:
            self.next_output_tov = tov_us
        if tov_us >= self.next_output_tov:
            self.next_output_tov = next_on_grid(tov_us, self.output_period_us)
            return True
        return False

    def restart(self) -> None:
        """Alignment restarted: the next IMU sample is due at once."""
        self.next_output_tov = None

    def sent(self, now_us: int) -> None:
        self.last_output_us = now_us

    def fallback_due(self, now_us: int) -> bool:
        return (self.last_output_us is None
                or now_us - self.last_output_us >= self.FALLBACK_PERIODS * self.output_period_us)

    def accuracy_due(self, now_us: int) -> bool:
        if now_us >= self.next_accuracy_us:
            self.next_accuracy_us = next_on_grid(now_us, self.accuracy_period_us)
            return True
        return False

    def diag_due(self, now_us: int) -> bool:
        if now_us >= self.next_diag_us:
            self.next_diag_us = next_on_grid(now_us, self.diag_period_us)
            return True
        return False
