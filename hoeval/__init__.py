"""hoeval: evaluation of hand-object reconstructions (metrics, scoring, leaderboards).

Metres inside; centimetres / millimetres only in reports, with the unit in the column name.
"""

from hoprep import __version__

__all__ = ["__version__"]
