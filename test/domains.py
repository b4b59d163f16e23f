"""The ROS domains of the tests that start processes: one table, so no two tests share one by accident.

conftest.py puts the run's own ids in QUAD_STABILITY_TEST_DOMAINS; `domain(slot)` is
the id of a named slot. Each slot is an index into that list; the processes of one
test never share a domain with another test's (a child left over from a killed run
must not hear the next test).
"""
import os

BLOCK_SIZE = 32  # ids per pytest run: ROS_DOMAIN_ID and 31 slots (the table below uses 29)
MAX_DOMAIN_ID = 232  # Fast DDS refuses larger ids (its port formula overflows)

SLOTS = {
    # test_launcher: one per process test (5)
    **{f"launcher{k}": k for k in range(5)},
    # test_shutdown: one per signal trial (3)
    **{f"shutdown{k}": 5 + k for k in range(3)},
    # test_bag
    "bag_roundtrip": 8, "bag_sigkill": 9, "bag_SIGINT": 10, "bag_SIGTERM": 11, "bag_timing": 12,
    "bag_stack": 13, "bag_estimator": 14, "bag_cmd_vel": 15, "bag_tools": 16,
    # --domain-base of a CLI with two jobs: it uses this id and the next (consecutive in a reserved block)
    "experiment": 17,  # and 18
    "push_cli": 19,  # and 20
    "live_params_cli": 21,
    "foxglove": 22,
    "namespaces": 23,
    "colcon": 24,
    "lockstep_order": 25,
    "namespaces_bag": 26,
    "sweep": 27,  # and 28: a two-job sweep on a local Ray
}


def domain(slot: str) -> int:
    ids = [int(v) for v in os.environ["QUAD_STABILITY_TEST_DOMAINS"].split(",")]
    # a shorter list given by the caller is shared in turn (its tests then run one after another)
    return ids[SLOTS[slot] % len(ids)]
