"""A witness of the machine's stalls beside a real-time test run: ``python stall_watch.py`` sleeps 2 ms at a time
and prints, as it happens (flushed, so a kill loses nothing), each wake-up that came more than
``STALL_S`` late: ``<CLOCK_MONOTONIC s> <late ms>``.

A process that sleeps is woken first when a core is free, so a late wake-up says no core was: the VM's vCPUs
descheduled by the host (steal time: 10-40 % measured on these machines with ``vmstat``), or every core busy.
A real-time run cut while this saw nothing of the kind was cut by the bench itself (one node's own stall: a
summary summed over the whole run every second did that), which tests/test_multiprocess.py's ``real_time``
fails at once rather than repeats.
"""
from __future__ import annotations

import signal
import sys
import time

#: a wake-up later than this is a stall, s (a quiet machine: under 1 ms); the TCU takes an input for lost 3 cycles
#: (30 ms) after its last frame, and a node already late by its own load needs less than that to pass it
STALL_S = 0.008
SLEEP_S = 0.002


def main() -> int:
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    while True:
        t = time.monotonic()
        time.sleep(SLEEP_S)
        late = time.monotonic() - t - SLEEP_S
        if late > STALL_S:
            print(f"{t:.4f} {late * 1e3:.1f}", flush=True)


if __name__ == "__main__":
    sys.exit(main())
