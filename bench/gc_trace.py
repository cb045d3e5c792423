"""Run a module as `python -m <module>` would, recording every cyclic-GC collection (bench_nano_budget --trace).

    python bench/gc_trace.py <output.tsv> <module> [args...]

Each collection becomes a line `start_monotonic_s  duration_s  generation  collected` in <output.tsv>,
written when the process exits (so that the recording does not disturb what it measures). The clock is
CLOCK_MONOTONIC, the one bench_nano_budget.py reads, so that pauses can be laid beside missed steps.
"""
from __future__ import annotations

import atexit
import gc
import runpy
import sys
import time


def main() -> None:
    output, module, *args = sys.argv[1:]
    collections: list[tuple[float, float, int, int]] = []
    started: list[float] = [0.0]
    clock = time.monotonic

    def on_gc(phase: str, info: dict) -> None:
        if phase == 'start':
            started[0] = clock()
        else:
            now = clock()
            collections.append((started[0], now - started[0], info['generation'], info['collected']))

    def write() -> None:
        with open(output, 'w') as handle:
            handle.writelines(f'{start:.6f}\t{duration:.6f}\t{generation}\t{collected}\n'
                              for start, duration, generation, collected in collections)

    gc.callbacks.append(on_gc)
    atexit.register(write)
    sys.argv = [module, *args]
    runpy.run_module(module, run_name='__main__', alter_sys=True)


if __name__ == '__main__':
    main()
