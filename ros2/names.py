"""ROS names for the tracked objects, and the checks of the names a user gives (topics, node
names), following ROS 2's rules (pure Python: no ROS needed)."""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Mapping

__all__ = ["topic_name", "object_names", "CameraTopics", "RosNameError", "topic_name_problem",
           "node_name_problem", "check_topic_name", "check_node_name", "TOPIC_RULE", "NODE_RULE",
           "SUBSTITUTIONS"]

TOPIC_RULE = ("a ROS topic name is tokens of letters, digits and _ separated by single '/', no token starting with "
              "a digit, no trailing '/', optionally a leading '/' or '~' (then '~/...'), {substitutions} allowed")
"""ROS 2's topic name rules in one line (https://design.ros2.org/articles/topic_and_service_names.html)."""
NODE_RULE = "a ROS node name is letters, digits and _, not starting with a digit"
SUBSTITUTIONS = ("node", "ns", "namespace")
"""The substitutions rcl expands in a topic name (``{node}``: the node's name, ``{ns}`` and
``{namespace}``: its namespace); any other is refused when the name is expanded."""
_MAX_NODE_NAME = 255
"""rmw's limit on a node name's length."""


class RosNameError(ValueError):
    """A topic or node name that ROS would refuse (the message is one line: the name, what is
    wrong, the rule)."""


def _word(c: str) -> bool:
    return c.isascii() and (c.isalnum() or c == "_")


def topic_name_problem(name: str) -> str | None:
    """What is wrong with the topic name ``name`` (None: valid), as ``rcl_validate_topic_name``
    judges it, and as the design article asks of the expanded name: no ``//``, ``~`` only as
    ``~`` or ``~/...``, only the substitutions rcl knows. Not expanded, so ``~/x`` and
    ``{node}/x`` are valid (the namespace a node runs in is checked when it resolves its names)."""
    if not isinstance(name, str):
        return f"it is a {type(name).__name__}, not a string"
    if not name:
        return "it is empty"
    if name.endswith("/"):
        return "it ends with '/'"
    brace = -1  # index of the open '{', -1 outside a substitution
    for i, c in enumerate(name):
        if brace >= 0:
            if c == "}":
                if name[brace + 1:i] not in SUBSTITUTIONS:
                    return (f"unknown substitution {name[brace:i + 1]} at {brace} (ROS knows "
                            + ", ".join(f"{{{s}}}" for s in SUBSTITUTIONS) + ")")
                brace = -1
            elif not _word(c):
                return f"the substitution at {brace} holds {c!r} (only letters, digits and _)"
        elif c == "{":
            brace = i
        elif c == "}":
            return f"the '}}' at {i} closes no '{{'"
        elif c == "~":
            if i:
                return f"'~' at {i} (only as the first character)"
        elif not (_word(c) or c == "/"):
            return f"{c!r} at {i} is not allowed"
    if brace >= 0:
        return f"the '{{' at {brace} is not closed"
    if name[0].isdigit():
        return "it starts with a digit"
    if name[0] == "~" and len(name) > 1 and name[1] != "/":
        return "'~' is not followed by '/'"
    for i, c in enumerate(name[:-1]):
        if c == "/":
            if name[i + 1] == "/":
                return f"'//' at {i}"
            if name[i + 1].isdigit():
                return f"the token at {i + 1} starts with a digit"
    return None


def node_name_problem(name: str) -> str | None:
    """What is wrong with the node name ``name`` (None: valid), as ``rmw_validate_node_name``
    judges it."""
    if not isinstance(name, str):
        return f"it is a {type(name).__name__}, not a string"
    if not name:
        return "it is empty"
    bad = next((i for i, c in enumerate(name) if not _word(c)), None)
    if bad is not None:
        return f"{name[bad]!r} at {bad} is not allowed"
    if name[0].isdigit():
        return "it starts with a digit"
    if len(name) > _MAX_NODE_NAME:
        return f"it is longer than {_MAX_NODE_NAME} characters"
    return None


def check_topic_name(name: str, what: str = "topic") -> str:
    """``name`` if it is a valid topic name, else RosNameError naming ``what`` (an option, a
    parameter), the problem and the rule."""
    problem = topic_name_problem(name)
    if problem is not None:
        raise RosNameError(f"{what} {name!r} is not a valid ROS topic name: {problem}; {TOPIC_RULE}")
    return name


def check_node_name(name: str, what: str = "node name") -> str:
    """``name`` if it is a valid node name, else RosNameError naming ``what``, the problem and
    the rule."""
    problem = node_name_problem(name)
    if problem is not None:
        raise RosNameError(f"{what} {name!r} is not a valid ROS node name: {problem}; {NODE_RULE}")
    return name


@dataclass
class CameraTopics:
    """A depth camera's two topics, as the node reads them and the player writes them."""

    depth_topic: str = "/camera/depth/image_rect_raw"
    info_topic: str = ""
    """"" = the depth topic's sibling ``camera_info``."""

    def resolved_info_topic(self) -> str:
        head, sep, _ = self.depth_topic.rpartition("/")
        return self.info_topic or f"{head}{sep}camera_info"

    def check(self, depth_what: str = "depth_topic", info_what: str = "info_topic") -> None:
        """RosNameError unless both topics (the derived CameraInfo topic included) are valid
        topic names; ``*_what``: how the message names each (an option, a parameter)."""
        check_topic_name(self.depth_topic, depth_what)
        if self.info_topic:
            check_topic_name(self.info_topic, info_what)
        else:  # a valid depth topic's sibling is valid; checked all the same
            check_topic_name(self.resolved_info_topic(), f"the CameraInfo topic derived from {depth_what}")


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
