"""Policy libraries (paper Sec. VIII): sub-policies stored with the workcell they were
trained for, retrieval by target space and occupancy, live scene updates, and library
builds from a workcell's regions."""

from urplanner_core.library.library import (
    Applicability,
    LibraryEntry,
    LibraryError,
    PolicyLibrary,
)
from urplanner_core.library.updates import ObstacleUpdate, SceneUpdateError, apply_updates

__all__ = [
    "Applicability",
    "LibraryEntry",
    "LibraryError",
    "ObstacleUpdate",
    "PolicyLibrary",
    "SceneUpdateError",
    "apply_updates",
]
