"""The README and the docs/ pages tell the truth about the commands, the parameters and the
topics; the README stays short, and every link between them resolves."""
import importlib.util
import os
import re

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DOCS = os.path.join(ROOT, "docs")
README_MAX_BYTES = 12_000  # read in five minutes (issue 13)


def read(*path):
    with open(os.path.join(ROOT, *path)) as f:
        return f.read()


def readme():
    return read("README.md")


def pages():
    """Every Markdown page under docs/: file name -> text."""
    return {name: read("docs", name) for name in sorted(os.listdir(DOCS)) if name.endswith(".md")}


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
    text = read("docs", "parameters.md")
    assert module.page_with_tables(text) == text, "run scripts/param_table.py --write"


def test_every_topic_the_nodes_use_is_in_the_topic_table():
    table = set(re.findall(r"^\| `([^`]+)` \|", read("docs", "topics.md"), re.M))  # the first column
    sources = ""
    for folder in ("quad_stability/nodes", "quad_stability_sim"):
        for name in os.listdir(os.path.join(ROOT, folder)):
            if name.endswith(".py"):
                with open(os.path.join(ROOT, folder, name)) as f:
                    sources += f.read()
    # every name given to create_publisher / _subscription / _service / _client
    topics = set(re.findall(r'create_(?:decoded_)?(?:publisher|subscription|service|client)\(\s*(?:(?:self|node),\s*)?\w+,\s*"([^"]+)"',
                            sources))
    assert {"joint_states", "cmd_vel", "sim/reset", "/clock"} <= topics  # the pattern still finds them
    topics = {t for t in topics if not t.startswith("gait_scheduler/")}  # parameter services
    missing = [t for t in sorted(topics) if t not in table]
    assert not missing, missing


# -- size and links ---------------------------------------------------------------------------------

def anchors(markdown: str) -> set:
    """GitHub's heading anchors: lower case, punctuation but '-' and '_' dropped, spaces to '-'."""
    out = set()
    for heading in re.findall(r"^#{1,6} +(.+?) *$", markdown, re.M):
        slug = re.sub(r"[^\w\- ]", "", heading.lower().replace("`", "")).replace(" ", "-")
        out.add(slug)
    return out


def relative_links(markdown: str) -> list:
    """The targets of [text](target) and ![alt](target) that are not URLs, outside code."""
    text = re.sub(r"```.*?```", "", markdown, flags=re.S)
    text = re.sub(r"`[^`\n]*`", "", text)
    return [t for t in re.findall(r"\]\(([^)\s]+)\)", text) if not re.match(r"[a-z][a-z0-9+.-]*:", t)]


def broken_links(path: str, markdown: str) -> list:
    """The relative links of a Markdown file (path from ROOT) whose file or heading does not exist."""
    broken = []
    for target in relative_links(markdown):
        file_part, _, fragment = target.partition("#")
        resolved = os.path.normpath(os.path.join(ROOT, os.path.dirname(path), file_part)) if file_part \
            else os.path.join(ROOT, path)
        if not os.path.exists(resolved):
            broken.append(target)
        elif fragment and fragment not in anchors(read(resolved)):
            broken.append(target)
    return broken


def test_the_readme_is_at_most_12_kb():
    size = len(readme().encode())
    assert size <= README_MAX_BYTES, f"README.md is {size} bytes; move detail into a docs/ page"


def test_the_readme_links_every_docs_page_and_every_link_resolves():
    linked = {os.path.normpath(t.partition("#")[0]) for t in relative_links(readme())}
    unlinked = [name for name in pages() if os.path.join("docs", name) not in linked]
    assert not unlinked, f"docs pages the README does not link: {unlinked}"
    broken = {path: broken_links(path, text) for path, text in
              [("README.md", readme())] + [(os.path.join("docs", n), t) for n, t in pages().items()]}
    broken = {path: links for path, links in broken.items() if links}
    assert not broken, broken


def test_the_link_check_sees_a_broken_link():
    assert broken_links("docs/x.md", "[a](topics.md) [b](nope.md) ![c](walk_snapshots.png) "
                                     "[d](topics.md#no-such-heading) [e](topics.md#topics) `[f](g.md)`") \
        == ["nope.md", "topics.md#no-such-heading"]


def test_every_docs_page_opens_with_a_title_and_a_one_line_purpose():
    for name, text in pages().items():
        lines = text.splitlines()
        assert lines[0].startswith("# ") and lines[1] == "" and lines[2] and lines[3] == "", name
