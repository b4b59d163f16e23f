#!/usr/bin/env python3
"""Prints the README's parameter tables (Markdown) from quad_stability/params.py."""
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
from quad_stability.params import NODE_PARAMS  # noqa: E402


def fmt(value):
    if isinstance(value, list):
        return "[" + ", ".join(f"{v:g}" for v in value) + "]"
    if isinstance(value, float):
        return f"{value:g}"
    return str(value).lower() if isinstance(value, bool) else str(value)


def tables() -> str:
    out = []
    for node, specs in NODE_PARAMS.items():
        out.append(f"**{node}**\n\n| parameter | default | allowed | meaning |\n|---|---|---|---|")
        for s in specs:
            out.append(f"| `{s.name}` | {fmt(s.default)} | {s.allowed()} | {s.description} |")
        out.append("")
    return "\n".join(out)


if __name__ == "__main__":
    print(tables())
