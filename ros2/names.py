"""ROS names for the tracked objects (pure Python: no ROS needed)."""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Mapping

__all__ = ["topic_name", "object_names", "CameraTopics"]


@dataclass
class CameraTopics:
    """A depth camera's two topics, as the node reads them and the player writes them."""

    depth_topic: str = "/camera/depth/image_rect_raw"
    info_topic: str = ""
    """"" = the depth topic's sibling ``camera_info``."""

    def resolved_info_topic(self) -> str:
        return self.info_topic or self.depth_topic.rsplit("/", 1)[0] + "/camera_info"


def topic_name(text: str) -> str:
    """A valid ROS name token for ``text``: letters, digits and single ``_``, not starting with a
    digit (ROS 2 names: https://design.ros2.org/articles/topic_and_service_names.html)."""
    name = re.sub(r"_+", "_", re.sub(r"[^A-Za-z0-9_]", "_", text)).strip("_") or "object"
    return f"obj_{name}" if name[0].isdigit() else name


def object_names(names: Mapping[int, str]) -> dict[int, str]:
    """Topic names by object id, made distinct (``_<id>`` appended where two would clash)."""
    base = {oid: topic_name(n) for oid, n in names.items()}
    counts: dict[str, int] = {}
    for n in base.values():
        counts[n] = counts.get(n, 0) + 1
    return {oid: (n if counts[n] == 1 else f"{n}_{oid}") for oid, n in base.items()}
