"""The suite on two workers (``-n 2 --dist loadgroup``, see ``pyproject.toml``): the Ray sweeps
run one after another on one worker, one Ray at a time, and so do the flights against the real
autopilots (SITL, PX4), started first, where they run with the rest (the README runs them apart,
in one process: at five times the wall clock they need the cores to themselves). Everything else
is spread over both workers."""

from __future__ import annotations

import pytest

GROUPS = {
    "autopilot": lambda item: item.get_closest_marker("sitl") or item.get_closest_marker("px4"),
    "ray": lambda item: item.path.name in ("test_sweep.py", "test_sweep_cluster.py"),
}


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    # the longest first, so that the short tests fill both workers' ends: the flights (one
    # worker's whole share where they run with the rest), the Ray sweeps (one unit of about 80 s),
    # then the tests marked slow, then the rest in their order
    order = {"autopilot": 0, "ray": 1}
    rank: dict[int, int] = {}
    for item in items:
        group = next((name for name, belongs in GROUPS.items() if belongs(item)), None)
        if group is not None:
            item.add_marker(pytest.mark.xdist_group(group))
        rank[id(item)] = order[group] if group is not None else (2 if item.get_closest_marker("slow") else 3)
    items.sort(key=lambda item: rank[id(item)])  # stable: each rank keeps its order
