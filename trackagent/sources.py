"""``trackagent.sources``: the depth sources of the Python API, importable as a module
(``from trackagent.sources import make_frame``) as well as an attribute
(``trackagent.sources.open(...)``); the implementation is ``trackagent.data.sources``."""

from trackagent.data.sources import (  # noqa: F401 - re-exported
    DepthSource,
    SourceError,
    SourceOptionError,
    make_frame,
    open,
    open_source,
    read_init_poses,
    read_intrinsics,
)

__all__ = ["DepthSource", "SourceError", "SourceOptionError", "make_frame", "open", "open_source",
           "read_intrinsics", "read_init_poses"]
