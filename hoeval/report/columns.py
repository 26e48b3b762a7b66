"""The leaderboard's standard columns: which metric, which statistic, unit, direction.

The statistic follows the benchmark tables (gSDF paper, Sec. 4.2): the MEDIAN Chamfer
distance over the test set, the MEAN of everything else. A column names its unit in its
header; values stay in the unit of the metric's name (``cd_hand_cm2`` is in cm^2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["Column", "STANDARD_COLUMNS", "column_for", "format_value"]


@dataclass(frozen=True)
class Column:
    """One leaderboard column.

    Attributes
    ----------
    metric : str
        The metric's name in summary.json / per_sample.csv (e.g. ``"cd_hand_cm2"``).
    label : str
        Short header as in the papers (e.g. ``"CD_h"``).
    unit : str
        Unit of the values, ASCII (``"cm^2"``, ``"cm"``, ``"%"``, ``"fraction"``).
    stat : str
        ``"mean"`` or ``"median"``: the statistic over samples the column shows.
    higher_is_better : bool
        Direction used to mark the best value and to read a difference as better or worse.
    digits : int
        Decimals shown in the tables (the JSON and CSV keep full precision).
    """

    metric: str
    label: str
    unit: str
    stat: str
    higher_is_better: bool
    digits: int = 3

    @property
    def header(self) -> str:
        """ASCII header with unit, statistic and direction, e.g. ``CD_h [cm^2] median, lower``."""
        direction = "higher" if self.higher_is_better else "lower"
        return f"{self.label} [{self.unit}] {self.stat}, {direction} is better"

    @property
    def display_unit(self) -> str:
        """Unit for HTML/Markdown: ``cm²``, ``0-1`` for fractions."""
        return "0-1" if self.unit == "fraction" else self.unit.replace("^2", "²").replace("^3", "³")

    @property
    def html_header(self) -> str:
        """Compact header for HTML/Markdown, e.g. ``CD_h [cm²] ↓``."""
        arrow = "↑" if self.higher_is_better else "↓"
        return f"{self.label} [{self.display_unit}] {arrow}"


STANDARD_COLUMNS: tuple[Column, ...] = (
    Column("cd_hand_cm2", "CD_h", "cm^2", "median", False),
    Column("fs_hand_1mm", "FS_h@1", "fraction", "mean", True),
    Column("fs_hand_5mm", "FS_h@5", "fraction", "mean", True),
    Column("cd_obj_cm2", "CD_o", "cm^2", "median", False, digits=2),
    Column("fs_obj_5mm", "FS_o@5", "fraction", "mean", True),
    Column("fs_obj_10mm", "FS_o@10", "fraction", "mean", True),
    Column("e_hand_cm", "E_h", "cm", "mean", False, digits=2),
    Column("e_obj_center_cm", "E_o", "cm", "mean", False, digits=2),
    # gSDF reports a higher contact ratio as better (a grasp should touch the object).
    Column("contact_ratio_pct", "Cr", "%", "mean", True, digits=1),
    Column("pen_depth_cm", "Pd", "cm", "mean", False, digits=2),
    Column("intersect_vol_cm3", "Iv", "cm^3", "mean", False, digits=2),
)


def column_for(metric: str) -> Column:
    """Return the standard column of ``metric``.

    Raises
    ------
    KeyError
        When ``metric`` is not one of the standard columns.
    """
    for col in STANDARD_COLUMNS:
        if col.metric == metric:
            return col
    raise KeyError(f"{metric!r} is not a leaderboard column "
                   f"(known: {', '.join(c.metric for c in STANDARD_COLUMNS)})")


def format_value(value: float | None, digits: int) -> str:
    """Format a table value; ``None`` or NaN become ``"-"`` (not reported / not computed)."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return f"{value:.{digits}f}"
