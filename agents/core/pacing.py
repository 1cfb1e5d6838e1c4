"""The periods of a paced trial: when each sample is due, how late it was done,
and how many periods were missed, counted as ros2_control counts overruns.

Sample s is released at its time r_s (t0 + s period while nothing is missed) and
must be done, its state sent, before its period ends at r_s + period. Done at
c_s, its lateness is c_s - r_s. Done L = c_s - (r_s + period) > 0 after its
period, it misses ceil(L / period) periods and the next sample is released at
the first period boundary after c_s (the loop skips ahead instead of running
late samples back to back). A neighbour's state that has not come by
r_s + hold periods ends the trial (``deadline``).

Pure arithmetic on integer nanoseconds: the clock is read by the caller."""

from __future__ import annotations

import numpy as np

from dilic.protocol.messages import Timing

DEFAULT_HOLD = 20  # periods an agent of a paced trial waits for a neighbour's late state


class Pacer:
    """The periods of one trial at one agent, from its t0 on this host's monotonic clock."""

    def __init__(self, t0: int, period: int, hold: int, samples: int) -> None:
        self.period, self.hold = period, hold
        self.release = t0  # when the next sample is due [ns]
        self.missed = 0
        self.late = np.zeros(samples, dtype=np.int64)  # lateness of each sample done [ns]
        self.done_count = 0
        self.last_miss = 0  # how many periods the last sample done missed
        self.last_late = 0  # and its lateness [ns]

    def due(self, now: int) -> bool:
        return now >= self.release

    def done(self, now: int) -> None:
        """The next sample was done (its state sent) at ``now``."""
        late = self.last_late = now - self.release
        if self.done_count < len(self.late):
            self.late[self.done_count] = late
        self.done_count += 1
        over = late - self.period
        if over > 0:
            self.last_miss = -(-over // self.period)  # ceil
            self.missed += self.last_miss
            self.release += (1 + self.last_miss) * self.period
        else:
            self.last_miss = 0
            self.release += self.period

    def overdue(self, now: int) -> bool:
        """The sample due has waited longer than the hold for its inputs."""
        return now > self.release + self.hold * self.period

    def next_wake(self, now: int) -> int:
        """When the pacing loop must look again: the release if it is ahead, else
        the next period boundary (while the sample waits for a neighbour's state)."""
        if now < self.release:
            return self.release
        return now + self.period - (now - self.release) % self.period

    def timing(self, clock_offset: float | None = None) -> Timing:
        late = self.late[: min(self.done_count, len(self.late))] / 1e9
        if not len(late):
            return Timing(periods=0, missed=self.missed, late_p50=0.0, late_p99=0.0, late_max=0.0,
                          clock_offset=clock_offset)
        p50, p99 = np.percentile(late, [50, 99])
        return Timing(periods=len(late), missed=self.missed, late_p50=float(p50), late_p99=float(p99),
                      late_max=float(late.max()), clock_offset=clock_offset)
