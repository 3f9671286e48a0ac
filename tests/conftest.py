"""The suite on two workers (``-n 2 --dist loadgroup``, see ``pyproject.toml``): the flights
against the real autopilots (SITL, PX4) run one after another on one worker, started first, as
they wait on the autopilot's clock more than they compute; the Ray sweeps share a worker too,
one Ray at a time. Everything else is spread over both workers."""

from __future__ import annotations

import pytest

GROUPS = {
    "autopilot": lambda item: item.get_closest_marker("sitl") or item.get_closest_marker("px4"),
    "ray": lambda item: item.path.name in ("test_sweep.py", "test_sweep_cluster.py"),
}


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    first: list[pytest.Item] = []
    rest: list[pytest.Item] = []
    for item in items:
        group = next((name for name, belongs in GROUPS.items() if belongs(item)), None)
        if group is not None:
            item.add_marker(pytest.mark.xdist_group(group))
        (first if group == "autopilot" else rest).append(item)
    items[:] = first + rest  # the longest group first: it is one worker's whole share
