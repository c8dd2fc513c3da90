"""Named datasets and ids: where ``ycbv-synth`` / ``ycbv-replica`` / ``ycbv`` live, opening
one by name or path, and parsing sequence and id lists (``48``, ``seq48``, ``48-53,55``)."""

from __future__ import annotations

import logging
import re
from pathlib import Path

from trackagent.data.bop import BopDataset
from trackagent.data.paths import data_root
from trackagent.errors import EvalError

log = logging.getLogger("trackagent")


DATASET_NAMES = ("ycbv-synth", "ycbv-replica", "ycbv")
"""Dataset names resolved as folders of the data root (``data_root()``, re-exported here);
anything else is a path."""


def resolve_dataset(name_or_path: str) -> Path:
    """A dataset name (``ycbv-synth``, ``ycbv-replica``, ``ycbv``) or a path -> its root."""
    if name_or_path in DATASET_NAMES:
        return data_root() / name_or_path
    return Path(name_or_path)


def parse_scene(text: str) -> int:
    """``48``, ``seq48``, ``000048`` -> 48."""
    m = re.fullmatch(r"(?:seq)?0*(\d+)", text.strip().lower())
    if not m:
        raise EvalError(f"bad sequence {text!r}: use e.g. 48, seq48 or 000048")
    return int(m.group(1))


def parse_ids(text: str) -> list[int]:
    """``48-53`` / ``1,5,7`` / ``48-50,52`` -> sorted ids."""
    out: set[int] = set()
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        a, sep, b = part.partition("-")
        try:
            lo = parse_scene(a)
            hi = parse_scene(b) if sep else lo
        except EvalError:
            raise EvalError(f"bad id list {text!r}: use e.g. 48-59 or 1,5,7") from None
        if hi < lo:
            raise EvalError(f"bad id range {part!r}: the end is smaller than the start")
        out.update(range(lo, hi + 1))
    if not out:
        raise EvalError(f"empty id list {text!r}")
    return sorted(out)


def open_dataset(name_or_path: str) -> BopDataset:
    """Open a dataset by name or path; EvalError / BopError explain a missing one."""
    root = resolve_dataset(name_or_path)
    if not root.exists():
        hint = {"ycbv-synth": "trackagent load ycbv-synth",
                "ycbv-replica": "trackagent load replica --poses ...",
                "ycbv": "trackagent load ycbv"}.get(name_or_path, "check the path")
        raise EvalError(f"dataset not found: {root} ({hint})")
    return BopDataset(root)
