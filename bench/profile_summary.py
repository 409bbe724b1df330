"""Summarise py-spy collapsed stacks (`py-spy record --format raw`): where the samples went.

    .venv/bin/python bench/profile_summary.py DIR_OR_FILES... [--top 30]

Prints, over every file given (or every *.txt in a directory), the functions with the most
samples on top of the stack (self) and anywhere on it (inclusive), as % of all samples.
bench/swarm_scale.py --profile DIR writes such files, one per agent process.
"""

from __future__ import annotations

import argparse
import re
import sys
from collections import Counter
from pathlib import Path

_LINE = re.compile(r"^(.*) (\d+)$")


def _frame(f: str) -> str:
    """'tick (agent/daemon.py:123)' -> 'tick (agent/daemon.py)': lines of one function together."""
    return re.sub(r":\d+\)$", ")", f.strip())


def summarise(paths: list[Path]) -> tuple[int, Counter[str], Counter[str]]:
    total = 0
    own: Counter[str] = Counter()
    incl: Counter[str] = Counter()
    for path in paths:
        for line in path.read_text(errors="replace").splitlines():
            m = _LINE.match(line)
            if not m:
                continue
            n = int(m.group(2))
            frames = [_frame(f) for f in m.group(1).split(";") if f]
            if not frames:
                continue
            total += n
            own[frames[-1]] += n
            for f in set(frames):
                incl[f] += n
    return total, own, incl


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("paths", type=Path, nargs="+")
    ap.add_argument("--top", type=int, default=30)
    a = ap.parse_args(argv)
    files: list[Path] = []
    for p in a.paths:
        files += sorted(p.rglob("*.txt")) if p.is_dir() else [p]
    total, own, incl = summarise(files)
    if not total:
        print("no samples")
        return 1
    for title, counts in (("self", own), ("inclusive", incl)):
        print(f"\n{title}: % of {total} samples over {len(files)} file(s)")
        for name, n in counts.most_common(a.top):
            print(f"{100.0 * n / total:6.1f}  {name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
