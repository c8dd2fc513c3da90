"""The generation manifest ``ROOT/<split>/synth_config.json``: which scenes a generator wrote
with which settings, and which scenes an unfinished generation still owes (``pending``).

It is rewritten atomically after every finished scene, so it is what makes generation
resumable: a scene counts as done when its folder exists (``write_scene`` renames a complete
scene into place) and the manifest records it with the same settings.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

from trackagent.files import write_text_atomic

__all__ = ["MANIFEST_NAME", "read_manifest", "scene_status", "SCENE_STATES"]

log = logging.getLogger("trackagent")

MANIFEST_NAME = "synth_config.json"
"""Written to ROOT/<split>/ as scenes finish: the resolved config of every scene."""
SCENE_STATES = ("done", "missing", "different")
"""``scene_status`` values: complete with the asked settings; not there (or left unfinished by
an interrupted generation: safe to generate); there but made otherwise or by something else."""


def read_manifest(split_dir: str | Path) -> dict:
    """The manifest of a generated split: ``{"generator", "kind", "config", "scenes":
    {"000048": entry}, "pending": {"000049": entry}}``; an empty one (no kind) when the file is
    absent or unreadable."""
    data: dict = {"generator": "trackagent.synth", "scenes": {}, "pending": {}}
    path = Path(split_dir) / MANIFEST_NAME
    if not path.is_file():
        return data
    try:
        old = json.loads(path.read_text())
        for key in ("scenes", "pending"):
            if isinstance(old.get(key), dict):
                data[key] = old[key]
        for key in ("kind", "config"):
            if key in old:
                data[key] = old[key]
    except (OSError, ValueError, AttributeError):
        log.warning("ignoring unreadable %s", path)
    return data


def _settings(entry: dict) -> str:
    """What decides a scene's content: the entry without the call's scene list and the objects
    found (a scene depends on the config, its id and, for a replica, its source)."""
    plain = json.loads(json.dumps(entry))
    plain.pop("objects", None)
    if isinstance(plain.get("config"), dict):
        plain["config"].pop("scenes", None)
    return json.dumps(plain, sort_keys=True)


def _entry(kind: str, config: dict, extra: dict) -> dict:
    return {"kind": kind, "config": config, **extra}


def scene_status(split_dir: str | Path, kind: str, config: dict, scenes: dict[int, dict]) -> dict[int, str]:
    """Per scene id of ``scenes`` (id -> the generator's extra entry fields, e.g. a replica's
    source): one of ``SCENE_STATES`` for ``kind`` / ``config`` in ``split_dir``."""
    split_dir = Path(split_dir)
    manifest = read_manifest(split_dir)
    want_by_id = {sid: _settings(_entry(kind, config, extra)) for sid, extra in scenes.items()}
    out = {}
    for sid, want in want_by_id.items():
        key = f"{sid:06d}"
        if not (split_dir / key).is_dir() or key in manifest["pending"]:
            out[sid] = "missing"
        elif key in manifest["scenes"] and _settings(manifest["scenes"][key]) == want:
            out[sid] = "done"
        else:
            out[sid] = "different"
    return out


def write_manifest(split_dir: Path, kind: str, config: dict, scenes: dict[int, dict],
                    pending: dict[int, dict] | None = None) -> None:
    """Record finished ``scenes`` (id -> extra entry fields) in ROOT/<split>/synth_config.json
    and drop them from its pending list; ``pending`` adds the scenes a generation is about to
    write. Atomic rewrite (a temp file renamed over the old one)."""
    path = Path(split_dir) / MANIFEST_NAME
    data = read_manifest(split_dir)
    data["kind"], data["config"] = kind, config
    for sid, extra in (pending or {}).items():
        data["pending"][f"{sid:06d}"] = _entry(kind, config, extra)
    for sid, extra in scenes.items():
        data["scenes"][f"{sid:06d}"] = _entry(kind, config, extra)
        data["pending"].pop(f"{sid:06d}", None)
    data["scenes"] = dict(sorted(data["scenes"].items()))
    if data["pending"]:
        data["pending"] = dict(sorted(data["pending"].items()))
    else:
        del data["pending"]
    path.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(path, json.dumps(data, indent=1) + "\n")
