"""Run the test suite again and again while other processes keep every core busy, to show it is
not flaky: a test that fails only under load is a bug to fix at its cause.

    python tests/stress.py [--runs 20] [--load N] [-- PYTEST_ARGS ...]

``--load`` busy processes (default: one per core) spin beside each run; every run's outcome and
wall time are printed, and the exit status is non-zero if any run failed.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import subprocess
import sys
import time


def _spin(stop: multiprocessing.synchronize.Event) -> None:
    x = 0
    while not stop.is_set():
        for _ in range(100_000):
            x = (x * 1103515245 + 12345) % 2**31


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--load", type=int, default=os.cpu_count() or 2, help="busy processes beside the tests")
    parser.add_argument("pytest_args", nargs="*", help="arguments for pytest (after --)")
    args = parser.parse_args(argv)
    stop = multiprocessing.Event()
    spinners = [multiprocessing.Process(target=_spin, args=(stop,), daemon=True) for _ in range(args.load)]
    for p in spinners:
        p.start()
    failed = 0
    try:
        for k in range(1, args.runs + 1):
            t0 = time.monotonic()
            command = [sys.executable, "-m", "pytest", "-p", "no:cacheprovider", *args.pytest_args]
            rc = subprocess.run(command).returncode
            failed += rc != 0
            outcome = "passed" if rc == 0 else f"FAILED (exit {rc})"
            print(f"run {k}/{args.runs}: {outcome} in {time.monotonic() - t0:.0f} s", flush=True)
    finally:
        stop.set()
        for p in spinners:
            p.join(timeout=5)
    print(f"{args.runs - failed} of {args.runs} runs passed under {args.load} busy processes")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
