"""Every pytest run keeps ROS on this host and has ROS domains no other run holds.

At collection, before any test imports rclpy, the run reserves a block of
`domains.BLOCK_SIZE` consecutive domain ids: the first block whose lock file (in
the temp dir, flock'ed until the run ends) no other process holds, so two pytest
runs on one host never hear each other. ROS_DOMAIN_ID becomes the block's first
id (the in-process tests' domain) and QUAD_STABILITY_TEST_DOMAINS the others
(test/domains.py hands them out to the tests that start processes). A run given
QUAD_STABILITY_TEST_DOMAINS explicitly (a comma list) uses those ids instead, and
ROS_DOMAIN_ID stays as given, so a caller that manages its own domains keeps them.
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


def pytest_configure(config):
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    if os.environ.get("QUAD_STABILITY_TEST_DOMAINS"):
        os.environ.setdefault("ROS_DOMAIN_ID", os.environ["QUAD_STABILITY_TEST_DOMAINS"].split(",")[0])
        return
    first = _reserve_block()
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
