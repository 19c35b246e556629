"""How well this machine itself keeps a 1 kHz deadline, with no I/O and no Python work to speak of.

    python benchmarks/machine_floor.py [--seconds 20] [--priority 50]

A cyclictest in miniature: one thread (SCHED_FIFO where permitted) sleeps to each 1 ms deadline
as the loop's RealTimeClock does (sleep, then spin the last 200 µs), then spins 200 µs as a
tick's work would, watching for gaps when it was not running at all. The ticks it wakes more
than 800 µs late are the floor under any loop's overrun figure on this machine (a virtual
machine's vCPU descheduled by its host shows here, whatever the priority).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

SPIN_S = 200e-6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--priority", type=int, default=50, help="SCHED_FIFO priority; 0: normal")
    args = parser.parse_args()
    scheduled = "normal scheduler"
    if args.priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.priority))
            scheduled = f"SCHED_FIFO {args.priority}"
        except PermissionError:
            scheduled = "normal scheduler (SCHED_FIFO not permitted)"
    clock = time.perf_counter
    n = int(args.seconds * 1000)
    late = np.empty(n)
    gaps, longest = 0, 0.0
    t0 = clock()
    for k in range(n):
        due = t0 + k * 1e-3
        if (left := due - clock()) > SPIN_S:
            time.sleep(left - SPIN_S)
        last = clock()
        while (now := clock()) < due:
            last = now
        late[k] = clock() - due
        end, last = clock() + SPIN_S, clock()
        while (now := clock()) < end:
            if now - last > 5e-4:
                gaps += 1
            longest = max(longest, now - last)
            last = now
    late_us = late * 1e6
    print(f"1 kHz for {args.seconds:g} s, {scheduled}:")
    print(f"  lateness median {np.median(late_us):.1f} µs   p99 {np.percentile(late_us, 99):.1f} µs   "
          f"max {late_us.max():.0f} µs")
    woken_late = late_us > 800
    print(f"  woken > 800 µs late: {woken_late.sum()} of {n} ticks ({woken_late.mean() * 100:.3f} %); "
          f"off the CPU > 0.5 ms while spinning: {gaps} times, longest {longest * 1e3:.2f} ms")


if __name__ == "__main__":
    main()
