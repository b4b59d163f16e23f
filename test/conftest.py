"""Every pytest run keeps ROS on this host and has ROS domains no other run holds.

At collection, before any test imports rclpy, the run reserves a block of
`domains.BLOCK_SIZE` consecutive domain ids: the first block whose lock file (in
the temp dir, flock'ed until the run ends) no other process holds, so two pytest
runs on one host never hear each other. ROS_DOMAIN_ID becomes the block's first
id (the in-process tests' domain) and QUAD_STABILITY_TEST_DOMAINS the others
(test/domains.py hands them out to the tests that start processes). A run given
QUAD_STABILITY_TEST_DOMAINS explicitly (a comma list) uses those ids instead, and
ROS_DOMAIN_ID stays as given, so a caller that manages its own domains keeps them.
Each pytest-xdist worker is a run of its own here: it reserves its own block.

The tests of SERIAL_MODULES carry the marker `serial`: they start processes (the
launcher, the CLIs, Ray, colcon) or measure wall time (realtime mode, deadlines,
rates), so they must have the machine to themselves. scripts/test.sh runs the others
on pytest-xdist workers (one per core) and then these one at a time.
"""
import fcntl
import os
import tempfile

import pytest

from domains import BLOCK_SIZE, MAX_DOMAIN_ID

_held_lock = None  # the open, locked file: the reservation lasts as long as this process


def _reserve_block() -> int:
    """First id of a free block, with the block's lock held; blocks start at BLOCK_SIZE (domain 0
    is everyone's default)."""
    global _held_lock
    lock_dir = os.path.join(tempfile.gettempdir(), "quad_stability_test_domains")
    os.makedirs(lock_dir, exist_ok=True)
    for first in range(BLOCK_SIZE, MAX_DOMAIN_ID + 2 - BLOCK_SIZE, BLOCK_SIZE):
        f = open(os.path.join(lock_dir, f"{first}.lock"), "w")
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.close()
            continue
        _held_lock = f
        return first
    raise RuntimeError(f"no free block of {BLOCK_SIZE} ROS domains: every lock in {lock_dir} is held")


SERIAL_MODULES = {
    # child processes: the launcher, the bag recorder, the CLIs, Ray, colcon
    "test_bag", "test_colcon", "test_experiment", "test_faults", "test_foxglove", "test_launcher",
    "test_live_params", "test_lockstep_order", "test_namespaces", "test_params_per_gait", "test_push",
    "test_shutdown", "test_sweep", "test_domain_blocks",
    # wall time: realtime mode and its deadlines, measured rates
    "test_nodes", "test_benchmarks", "test_pybullet_backend",
}


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.path.stem in SERIAL_MODULES:
            item.add_marker(pytest.mark.serial)


RESERVED_BY = "QUAD_STABILITY_TEST_DOMAINS_RESERVED_BY"  # the pid whose reservation the ids are


def pytest_configure(config):
    config.addinivalue_line("markers", "serial: needs the machine to itself (scripts/test.sh runs these one at a time)")
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    # an xdist worker inherits its controller's environment: ids the controller reserved are
    # not the worker's (two workers' in-process stacks on one domain hear each other's ticks)
    inherited = os.environ.get(RESERVED_BY) not in (None, str(os.getpid()))
    if os.environ.get("QUAD_STABILITY_TEST_DOMAINS") and not inherited:
        os.environ.setdefault("ROS_DOMAIN_ID", os.environ["QUAD_STABILITY_TEST_DOMAINS"].split(",")[0])
        return
    first = _reserve_block()
    os.environ[RESERVED_BY] = str(os.getpid())
    os.environ["ROS_DOMAIN_ID"] = str(first)
    os.environ["QUAD_STABILITY_TEST_DOMAINS"] = ",".join(str(first + k) for k in range(1, BLOCK_SIZE))


def pytest_unconfigure(config):
    if _held_lock is not None:
        _held_lock.close()  # the block is free again


@pytest.fixture
def ctx():
    """An rclpy Context of the test's own (Jazzy has no `with rclpy.init()`)."""
    import rclpy
    from rclpy.context import Context
    context = Context()
    rclpy.init(context=context)
    yield context
    context.shutdown()
