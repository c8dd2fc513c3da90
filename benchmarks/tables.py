"""Merge the summaries of several `trackagent eval` runs into one Table-1-style Markdown table.

    python benchmarks/tables.py LABEL=EVAL_DIR[:TRACKER] ... > table.md

Each argument names a column pair: the tracker TRACKER (default: the run's only tracker) of the
eval directory EVAL_DIR, shown as LABEL. Used for the README's Table-1 / Table-2 analogs.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from trackagent.score.summary import table_markdown


def merged(specs: list[str]) -> dict:
    out = None
    for spec in specs:
        label, _, rest = spec.partition("=")
        path, _, tracker = rest.partition(":")
        summary = json.loads((Path(path) / "summary.json").read_text())
        tracker = tracker or next(iter(summary["trackers"]))
        if out is None:
            out = {**summary, "trackers": {}}
        out["trackers"][label] = summary["trackers"][tracker]
        out["protocol"] = {**out["protocol"], "reinit": "per column" if out["protocol"]["reinit"] !=
                           summary["protocol"]["reinit"] else summary["protocol"]["reinit"]}
    return out


if __name__ == "__main__":
    print(table_markdown(merged(sys.argv[1:])))
