"""What a paced agent asks of its host: absolute-deadline sleeps, a small timer
slack, and, where the system allows, real-time scheduling and CPU affinity.

Python 3.11 has no ``time.clock_nanosleep``: it is called from libc through
ctypes (the call releases the GIL). The sleep ends ``spin`` early and the rest
is waited out awake, yielding the CPU (``os.sched_yield``), since a wake-up is
late by tens of microseconds on a virtual machine. Measured here at 1 kHz
(docs/benchmarks.md): no spin, p50 50-57 us late; spinning on ``time.sleep(0)``
(itself 32 us a call), 19 us; on ``sched_yield``, 0.5-0.6 us.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys
import time

CLOCK_MONOTONIC = 1  # linux/time.h; time.monotonic_ns reads this clock
TIMER_ABSTIME = 1
PR_SET_TIMERSLACK = 29
EINTR = 4


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


def _libc():
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        libc.clock_nanosleep.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.POINTER(_Timespec),
                                         ctypes.POINTER(_Timespec)]
        return libc
    except (OSError, AttributeError):
        return None


_LIBC = _libc()


def sleep_until(t: int, spin: int = 0) -> None:
    """Return at monotonic time ``t`` [ns], not before: an absolute sleep to
    ``t - spin``, then the rest awake."""
    wake = t - spin
    if _LIBC is not None:
        ts = _Timespec(wake // 1_000_000_000, wake % 1_000_000_000)
        while _LIBC.clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, ctypes.byref(ts), None) == EINTR:
            pass
    else:  # no absolute sleep here: a relative one
        rest = wake - time.monotonic_ns()
        if rest > 0:
            time.sleep(rest / 1e9)
    while time.monotonic_ns() < t:
        os.sched_yield()


def _threads() -> list[int]:
    """The ids of this process's threads (Linux: /proc/self/task; elsewhere none known)."""
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except (FileNotFoundError, ValueError):
        return []


def prepare(*, rt_priority: int | None = None, cpus: list[int] | None = None) -> list[str]:
    """Set up the calling thread for paced work: timer slack of 1 ns, and if asked
    SCHED_FIFO at ``rt_priority`` (this thread only) and the CPUs ``cpus`` (every
    thread of the process, and those it starts later). Returns what could not be
    done, each with what it needs (the agent runs on without it)."""
    problems = []
    if _LIBC is not None:
        _LIBC.prctl(PR_SET_TIMERSLACK, 1, 0, 0, 0)
    if cpus:
        try:
            os.sched_setaffinity(0, cpus)
            # and every thread the process already has (numpy's import starts OpenBLAS's
            # worker, before this runs): threads started later inherit the affinity
            for tid in _threads():
                try:
                    os.sched_setaffinity(tid, cpus)
                except ProcessLookupError:  # ended meanwhile
                    pass
        except (OSError, ValueError) as err:
            problems.append(f"CPU affinity {cpus}: {err} (give CPUs this machine has: 0..{os.cpu_count() - 1})")
    if rt_priority is not None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rt_priority))
        except (OSError, AttributeError) as err:
            problems.append(f"real-time priority {rt_priority}: {err} (it needs CAP_SYS_NICE, or "
                            f"LimitRTPRIO={rt_priority} in the systemd unit, or an rtprio limit in "
                            "/etc/security/limits.conf)")
    return problems
