"""The test runs' ROS domains (conftest.py): every pytest-xdist worker holds a block of its own.

A worker inherits its controller's environment, ids included; were they used, two
workers' in-process stacks would share ROS_DOMAIN_ID and hear each other's ticks.
"""
import os
import subprocess
import sys


def test_each_xdist_worker_reserves_its_own_block_of_domains(tmp_path):
    out = tmp_path / "ids"
    out.mkdir()
    (tmp_path / "test_ids.py").write_text(
        "import os, pytest\n"
        "@pytest.mark.parametrize('k', range(2))\n"
        "def test_id(k):\n"
        f"    path = os.path.join({str(out)!r}, os.environ['PYTEST_XDIST_WORKER'])\n"
        "    with open(path, 'w') as f:\n"
        "        f.write(os.environ['ROS_DOMAIN_ID'] + ' ' + os.environ['QUAD_STABILITY_TEST_DOMAINS'])\n")
    here = os.path.dirname(os.path.abspath(__file__))
    (tmp_path / "conftest.py").write_text(  # the suite's own hooks, loaded under another name
        "import importlib.util, sys\n"
        f"sys.path.insert(0, {here!r})\n"
        f"spec = importlib.util.spec_from_file_location('suite_conftest', {os.path.join(here, 'conftest.py')!r})\n"
        "suite = importlib.util.module_from_spec(spec)\n"
        "spec.loader.exec_module(suite)\n"
        "pytest_configure, pytest_unconfigure = suite.pytest_configure, suite.pytest_unconfigure\n")
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTEST_")}
    run = subprocess.run([sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-q", "-n", "2", "--dist", "each",
                          "--rootdir", str(tmp_path), str(tmp_path / "test_ids.py")],
                         cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stdout + run.stderr
    ids = [p.read_text().split() for p in sorted(out.iterdir())]
    assert len(ids) == 2, ids  # both workers ran the tests (--dist each)
    (first_a, block_a), (first_b, block_b) = ids
    assert first_a != first_b, ids
    assert not set(block_a.split(",")) & set(block_b.split(",")), ids
    assert os.environ["ROS_DOMAIN_ID"] not in (first_a, first_b)  # nor the ids of this run
