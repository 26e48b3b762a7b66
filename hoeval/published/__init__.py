"""Published results shipped as data: the rows a leaderboard compares against.

The numbers live in ``gsdf_cvpr2023.json`` next to this module (package data), copied from
the gSDF paper (Chen, Chen, Schmid, Laptev, CVPR 2023), Tables 5 (ObMan) and 6 (DexYCB),
with the source of each row and the evaluation conventions as far as the paper states them.
They are never re-computed: a leaderboard shows them as published.

Examples
--------
>>> rows = load_published("obman")
>>> [r.method for r in rows][-1], rows[-1].values["cd_hand_cm2"], rows[-1].table
('gSDF', 0.112, 'Table 5')
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from importlib import resources
from typing import Any

from hoprep.errors import InputError

__all__ = ["PublishedRow", "load_published", "published_datasets"]

DATA_FILE = "gsdf_cvpr2023.json"


@dataclass(frozen=True)
class PublishedRow:
    """One published result.

    Attributes
    ----------
    method : str
        Method name as in the paper's table.
    dataset : str
        ``"obman"`` or ``"dexycb"``.
    values : dict of str -> float or None
        Metric name (architecture.md names, units in the name) -> published value; None when
        the table does not report it.
    statistics : dict of str -> str
        ``"mean"`` or ``"median"`` per metric (CD is the median over the test set).
    paper, table : str
        Where the numbers come from (e.g. the gSDF paper, ``"Table 5"``).
    split : str
        Test split as described in the paper.
    n_samples : int
        Size of the test set the numbers were computed on.
    conventions : dict
        Evaluation conventions as far as known; None where the paper does not say.
    note : str
        Anything a reader must know about this row (e.g. "object-only method").
    conventions_note : str
        How the conventions of the whole table are known (shared by its rows).
    """

    method: str
    dataset: str
    values: dict[str, float | None]
    statistics: dict[str, str]
    paper: str
    table: str
    split: str
    n_samples: int
    conventions: dict[str, Any] = field(default_factory=dict)
    note: str = ""
    conventions_note: str = ""

    @property
    def source(self) -> str:
        """One-line citation, e.g. ``gSDF (CVPR 2023), Table 5``."""
        return f"{self.paper}, {self.table}"


def _load_data() -> dict[str, Any]:
    text = resources.files(__package__).joinpath(DATA_FILE).read_text(encoding="utf-8")
    return json.loads(text)


def published_datasets() -> list[str]:
    """The datasets that have published rows (``["dexycb", "obman"]``)."""
    return sorted(_load_data()["tables"])


def load_published(dataset: str) -> list[PublishedRow]:
    """Return the published rows of ``dataset``, in the order of the paper's table.

    Parameters
    ----------
    dataset : str
        ``"obman"`` or ``"dexycb"`` (case-insensitive).

    Returns
    -------
    list of PublishedRow

    Raises
    ------
    InputError
        When no published table exists for ``dataset``.
    """
    data = _load_data()
    key = dataset.lower()
    if key not in data["tables"]:
        raise InputError(None, f"no published results for dataset {dataset!r} "
                               f"(available: {', '.join(sorted(data['tables']))})")
    table = data["tables"][key]
    src = data["source"]
    paper = f"{src['paper'].split(':')[0]} ({src['authors'].split(',')[0].split()[-1]} et al., {src['venue']})"
    rows = []
    for row in table["rows"]:
        rows.append(PublishedRow(
            method=row["method"], dataset=table["dataset"], values=dict(row["values"]),
            statistics=dict(data["statistics"]), paper=paper, table=table["table"],
            split=table["split"], n_samples=int(table["n_samples"]),
            conventions=dict(table["conventions"]),
            note=row.get("note", ""), conventions_note=table.get("conventions_note", "")))
    return rows
