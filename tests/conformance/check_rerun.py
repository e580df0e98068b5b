#!/usr/bin/env python3
"""Read a dexloop .rrd back with the rerun-sdk package and check rows per entity path.

Usage: check_rerun.py FILE.rrd EXPECT_JSON

EXPECT_JSON maps entity paths (without the leading '/') to the number of rows (log calls) the
recording must hold on them. Every temporal chunk must carry the `frame` and `log_time` timelines.
Exits 0 if the file matches, 1 with one line per problem otherwise, 2 on bad usage.
"""

import json
import sys
from collections import Counter
from pathlib import Path

try:
    from rerun.experimental import RrdReader
except ImportError:  # pragma: no cover - environment problem, not a conformance failure
    print("check_rerun.py: rerun-sdk 0.36 is missing: pip install rerun-sdk==0.36.3", file=sys.stderr)
    sys.exit(2)


def main():
    if len(sys.argv) != 3:
        print(__doc__, file=sys.stderr)
        return 2
    expect = json.loads(Path(sys.argv[2]).read_text())
    rows = Counter()
    problems = []
    for chunk in RrdReader(sys.argv[1]).stream():
        path = chunk.entity_path.lstrip("/")
        if chunk.is_static:
            continue
        timelines = set(chunk.timeline_names)
        if not {"frame", "log_time"} <= timelines:
            problems.append(f"{path}: chunk timelines {sorted(timelines)}")
        rows[path] += chunk.num_rows
    for path, want in sorted(expect.items()):
        if rows.get(path, 0) != want:
            problems.append(f"{path}: {rows.get(path, 0)} rows, expected {want}")
    for p in problems:
        print(p)
    if not problems:
        print(f"check_rerun.py: {sys.argv[1]} matches ({len(rows)} entities, {sum(rows.values())} rows)")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
