"""The periods of a paced trial (core.pacing) and the host's sleeps (realtime)."""

from __future__ import annotations

import time

import pytest

from dilic.agents.transport import realtime
from dilic.agents.core.pacing import Pacer

MS = 1_000_000


def test_a_sample_done_within_its_period_releases_the_next_one_period_on():
    p = Pacer(t0=10 * MS, period=MS, hold=5, samples=4)
    assert not p.due(10 * MS - 1) and p.due(10 * MS)
    p.done(10 * MS + 300_000)  # 0.3 ms after its time: within its period
    assert (p.missed, p.release, p.last_late) == (0, 11 * MS, 300_000)
    p.done(12 * MS)  # done exactly as its period ends: not missed
    assert (p.missed, p.release) == (0, 12 * MS)


def test_a_late_sample_counts_ceil_of_its_overrun_and_the_loop_skips_ahead():
    """ros2_control's rule: done L after its period ended, ceil(L / period) periods are missed
    and the next sample is released at the first period boundary after it was done."""
    p = Pacer(t0=0, period=MS, hold=5, samples=4)
    p.done(2 * MS + 500_000)  # its period ended at 1 ms: 1.5 periods over
    assert (p.missed, p.last_miss, p.release) == (2, 2, 3 * MS)
    p.done(3 * MS + MS + 1)  # one ns over
    assert (p.missed, p.last_miss, p.release) == (3, 1, 5 * MS)


def test_a_sample_waiting_longer_than_the_hold_is_overdue():
    p = Pacer(t0=0, period=MS, hold=3, samples=4)
    assert not p.overdue(3 * MS) and p.overdue(3 * MS + 1)
    # the loop looks again at the release, then at each period boundary while it waits
    assert p.next_wake(-5) == 0 and p.next_wake(1) == MS and p.next_wake(MS) == 2 * MS


def test_timing_gives_the_trials_lateness_percentiles_in_seconds():
    p = Pacer(t0=0, period=MS, hold=3, samples=100)
    for s in range(100):
        p.done(p.release + (s + 1) * 1000)  # 1 .. 100 us late
    t = p.timing(clock_offset=2e-6)
    assert (t.periods, t.missed, t.clock_offset) == (100, 0, 2e-6)
    assert t.late_p50 == pytest.approx(50.5e-6) and t.late_p99 == pytest.approx(99.01e-6)
    assert t.late_max == pytest.approx(100e-6)
    assert Pacer(t0=0, period=MS, hold=3, samples=5).timing().periods == 0


def test_sleep_until_never_returns_early():
    for spin in (0, 200_000):
        t = time.monotonic_ns() + 3 * MS
        realtime.sleep_until(t, spin)
        assert time.monotonic_ns() >= t
    realtime.sleep_until(time.monotonic_ns() - MS)  # a time already past: at once


@pytest.mark.parametrize("spin", [0, 100_000], ids=["asleep", "spin-100us"])
def test_sleep_until_wakes_soon_after_its_time(spin):
    # the median over 20 tries of how late it returns: a loaded 2-core machine wakes a sleeper
    # within ~0.1 ms; 2 ms (two periods at 1 kHz) only fails a sleep that aims late or sleeps
    # relative to a wrong time, not a busy host
    over = []
    for _ in range(20):
        t = time.monotonic_ns() + 2 * MS
        realtime.sleep_until(t, spin)
        over.append(time.monotonic_ns() - t)
    over.sort()
    assert over[0] >= 0
    assert (over[9] + over[10]) / 2 < 2 * MS, [f"{o / MS:.3f} ms" for o in over]
    # a time already past returns at once, whatever the spin
    t = time.monotonic_ns()
    realtime.sleep_until(t - 10 * MS, spin)
    assert time.monotonic_ns() - t < 2 * MS


def test_real_time_settings_the_host_refuses_are_reported_with_what_they_need():
    problems = realtime.prepare(cpus=[10_000])
    assert len(problems) == 1 and "CPU affinity [10000]" in problems[0] and "give CPUs this machine has" in problems[0]
