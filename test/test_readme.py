"""The README tells the truth about the commands, the parameters and the topics."""
import importlib.util
import os
import re

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def readme():
    with open(os.path.join(ROOT, "README.md")) as f:
        return f.read()


def test_the_first_code_block_holds_exactly_the_two_commands_and_they_exist():
    block = re.search(r"```\n(.*?)```", readme(), re.S).group(1).strip().splitlines()
    assert block == ["./scripts/demo.sh", "./scripts/test.sh"]
    for command in block:
        path = os.path.join(ROOT, command)
        assert os.path.isfile(path) and os.access(path, os.X_OK), command


def test_the_parameter_tables_are_current():
    spec = importlib.util.spec_from_file_location("param_table", os.path.join(ROOT, "scripts", "param_table.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    text = readme()
    assert module.readme_with_tables(text) == text, "run scripts/param_table.py --write"


def test_every_topic_the_nodes_use_is_in_the_topic_table():
    table = readme().split("## Topics", 1)[1].split("## Parameters", 1)[0]
    sources = ""
    for folder in ("quad_stability/nodes", "quad_stability_sim"):
        for name in os.listdir(os.path.join(ROOT, folder)):
            if name.endswith(".py"):
                with open(os.path.join(ROOT, folder, name)) as f:
                    sources += f.read()
    # every name given to create_publisher / _subscription / _service / _client
    topics = set(re.findall(r'create_(?:publisher|subscription|service|client)\(\s*\w+,\s*"([^"]+)"', sources))
    assert {"joint_states", "cmd_vel", "sim/reset", "/clock"} <= topics  # the pattern still finds them
    topics = {t for t in topics if not t.startswith("gait_scheduler/")}  # parameter services
    missing = [t for t in sorted(topics) if f"`{t}`" not in table]
    assert not missing, missing
