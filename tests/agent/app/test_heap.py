"""The process's heap: glibc's mmap threshold held fixed, so freed refit buffers leave the
resident set."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from agent.app.heap import return_freed_memory


def resident_kib() -> int:
    with open("/proc/self/status") as status:
        return next(int(line.split()[1]) for line in status if line.startswith("VmRSS"))


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_freed_blocks_below_the_old_threshold_leave_the_resident_set() -> None:
    """After a 64 MB block is freed glibc would serve 16 MB blocks from its heap and keep them;
    with the threshold fixed, 20 of them freed give their memory back."""
    assert return_freed_memory()
    big = np.ones(8 * 2**20)  # 64 MB, mapped and unmapped: the threshold would rise to 32 MB
    del big
    before = resident_kib()
    blocks = [np.ones(2 * 2**20) for _ in range(20)]  # 20 x 16 MB
    assert resident_kib() - before > 200_000
    del blocks
    assert resident_kib() - before < 50_000
