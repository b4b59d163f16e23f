#!/usr/bin/env python3
"""The parameter tables of docs/parameters.md (Markdown) from quad_stability/params.py: default,
allowed range, how a change at run time takes effect (`live`) and meaning; a per-gait
parameter's walk. and trot. forms are named once under its node's table.

`param_table.py` prints them; `param_table.py --write` puts them into docs/parameters.md
between the `<!-- params -->` markers (test_readme checks they are current).
"""
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
from quad_stability.params import GAITS, NODE_PARAMS  # noqa: E402


def fmt(value):
    if isinstance(value, list):
        return "[" + ", ".join(f"{v:g}" for v in value) + "]"
    if isinstance(value, float):
        return f"{value:g}"
    return str(value).lower() if isinstance(value, bool) else str(value)


def tables() -> str:
    out = []
    for node, specs in NODE_PARAMS.items():
        out.append(f"**{node}**\n\n| parameter | default | allowed | live | meaning |\n|---|---|---|---|---|")
        for s in specs:
            name = f"`{s.name}` (per gait)" if s.per_gait else f"`{s.name}`"
            out.append(f"| {name} | {fmt(s.default)} | {s.allowed()} | {s.live} | {s.description} |")
        per_gait = [s.name for s in specs if s.per_gait]
        if per_gait:
            forms = " and ".join(f"`{g}.<name>`" for g in GAITS)
            out.append(f"\nPer gait: each of {', '.join(f'`{n}`' for n in per_gait)} also as {forms} "
                       f"(e.g. `{GAITS[0]}.{per_gait[0]}`), with the same type, range and live rule; "
                       "unset, the gait uses the plain value.")
        out.append("")
    return "\n".join(out)


BEGIN, END = "<!-- params -->", "<!-- /params -->"
PAGE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "docs", "parameters.md")


def page_with_tables(text: str) -> str:
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    return f"{head}{BEGIN}\n{tables()}\n{END}{tail}"


if __name__ == "__main__":
    if "--write" in sys.argv:
        with open(PAGE) as f:
            text = page_with_tables(f.read())
        with open(PAGE, "w") as f:
            f.write(text)
    else:
        print(tables())
