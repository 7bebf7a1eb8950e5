"""Fixtures shared by the test modules, and the order in which the test files run."""

from __future__ import annotations

import pytest

from dvmc.robot import UR5Model

#: the test files that take longest (whole workcells: launched processes, browsers, MuJoCo,
#: many-robot runs), by their seconds with ``--durations`` on a loaded 2-core machine, longest
#: first, but for ``test_hardware.py``: its arms run in wall-clock time against fake
#: controllers, and a starved machine can cost such a run a block (docs/limitations.md), so it
#: comes after the files whose launched runs start many processes and is expected to start
#: when ``test_runtime.py`` ends, beside worlds of one process. They run first and every other
#: file after them in its usual order: ``make test`` (``-n 2 --dist loadfile
#: --no-loadscope-reorder``) hands each file to one worker whole, in this order, so the short
#: files are the last ones handed out and the two workers end together. A file missing here
#: only runs later; no test depends on the order.
LONGEST_FIRST = (
    "test_runtime.py",
    "test_mujoco.py",
    "test_multirouter.py",
    "test_viewer.py",
    "test_frozen_geometry.py",
    "test_hardware.py",
    "test_eight_on_a_line.py",
    "test_team_sizes.py",
    "test_perception.py",
    "test_workcell_runs.py",
    "test_frozen_robot.py",
    "test_campaign.py",
    "test_humans_in_workcell.py",
    "test_interrupts.py",
    "test_tls.py",
)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """The files of :data:`LONGEST_FIRST` first, in that order; the order of the tests within
    a file and of the other files is kept (a stable sort)."""
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))


@pytest.fixture(scope="session")
def ur5() -> UR5Model:
    """The UR5 at the world origin (immutable: one for the whole test run)."""
    return UR5Model()
