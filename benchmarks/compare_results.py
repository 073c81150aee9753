"""Two `bench run all` outputs side by side: which results.json leaves and which CSV columns differ.

    python benchmarks/compare_results.py reports_a/tiny reports_b/tiny

Used to show that a change moves no result: after a restructuring only time fields (wall_s,
step_s, stage_s, ...), the folder paths and time columns (Table 4, training wall, error vs time)
may differ, and every run key must be the same.
"""

from __future__ import annotations

import argparse
import collections
import csv
import json
import re
from pathlib import Path


def differing_leaves(x, y, path: str, out: list[tuple[str, str]]) -> None:
    if isinstance(x, dict) and isinstance(y, dict):
        for k in sorted(set(x) | set(y)):
            if k not in x or k not in y:
                out.append((f"{path}/{k}", "missing on one side"))
            else:
                differing_leaves(x[k], y[k], f"{path}/{k}", out)
    elif isinstance(x, list) and isinstance(y, list):
        if len(x) != len(y):
            out.append((path, f"length {len(x)} vs {len(y)}"))
            return
        for i, (u, v) in enumerate(zip(x, y)):
            differing_leaves(u, v, f"{path}[{i}]", out)
    elif x != y and not (x != x and y != y):  # NaN on both sides is equal
        out.append((path, f"{str(x)[:40]} vs {str(y)[:40]}"))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("a", type=Path, help="a reports/PRESET folder")
    p.add_argument("b", type=Path, help="another")
    args = p.parse_args()
    out: list[tuple[str, str]] = []
    differing_leaves(
        json.loads((args.a / "results.json").read_text()), json.loads((args.b / "results.json").read_text()), "", out
    )
    pattern = collections.OrderedDict()
    for path, what in out:
        pattern.setdefault(re.sub(r"\[\d+\]", "[]", path), what)
    print(f"results.json: {len(out)} differing leaves in {len(pattern)} places")
    for path, what in pattern.items():
        print(f"  {path} | {what}")
    for f in sorted(args.a.glob("*.csv")):
        a, b = list(csv.reader(open(f))), list(csv.reader(open(args.b / f.name)))
        if a == b:
            print(f"{f.name}: identical")
            continue
        columns = collections.Counter(h for r, s in zip(a[1:], b[1:]) for h, u, v in zip(a[0], r, s) if u != v)
        print(f"{f.name}: differs in {dict(columns)} (rows {len(a)} vs {len(b)}, same header: {a[0] == b[0]})")


if __name__ == "__main__":
    main()
