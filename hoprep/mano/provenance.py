"""Which MANO model made a hand: a fingerprint the synthetic benchmark records in its metas and
the readers check, so that data made with one model is never read with another.

The synthetic hands are posed MANO hands: read with a different model (the stand-in's data with
the official ``--mano-root``, or the reverse) their vertices and the model's faces no longer
belong together and every pair would be rejected as double-sided. The metas therefore carry
``synth_mano = {"fingerprint", "standin", "side"}`` (ObMan: a key of ``meta/<id>.pkl``; DexYCB:
a key of each sequence's ``meta.yml``; real readers ignore the extra key), and the adapters
stop with :class:`ManoMismatchError` before the first pair when it differs from the model in
use.
"""

from __future__ import annotations

import hashlib
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from hoprep.errors import HoprepError, InputError

#: The meta key (ObMan pickle, DexYCB ``meta.yml``) that records the model.
PROVENANCE_KEY = "synth_mano"
_DECIMALS = 6   # micrometres: far below any difference between two hand models


class ManoMismatchError(HoprepError):
    """The data was made with another MANO model than the one in use.

    Not an :class:`~hoprep.errors.InputError` on purpose: it is not a broken sample that a
    batch run skips, but a wrong run that must stop.
    """


def fingerprint(v_template: np.ndarray, shapedirs: np.ndarray) -> str:
    """16 hex digits of SHA-256 over the template and shape directions, rounded to 1e-6.

    Rounding makes the value the same on every machine (the stand-in is regenerated, not
    shipped); ``+ 0.0`` turns a rounded ``-0.0`` into ``0.0``.
    """
    digest = hashlib.sha256()
    for array in (v_template, shapedirs):
        values = np.round(np.asarray(array, dtype=np.float64), _DECIMALS) + 0.0
        digest.update(str(values.shape).encode())
        digest.update(np.ascontiguousarray(values, dtype="<f8").tobytes())
    return digest.hexdigest()[:16]


def model_fingerprint(model) -> str:
    """:func:`fingerprint` of a :class:`~hoprep.mano.ManoModel`."""
    return fingerprint(model.v_template, model.shapedirs)


@lru_cache(maxsize=2)
def standin_fingerprint(side: str) -> str:
    """The fingerprint of the license-free stand-in's ``side`` hand (from the generator)."""
    from hoprep.mano.standin import build_standin_model, mirror_model

    model = build_standin_model()
    model = model if side == "right" else mirror_model(model)
    return fingerprint(model["v_template"], model["shapedirs"])


def model_identity(model) -> dict[str, Any]:
    """What the synthetic metas record under :data:`PROVENANCE_KEY` (plain data)."""
    fp = model_fingerprint(model)
    return {"fingerprint": fp, "standin": fp == standin_fingerprint(model.side),
            "side": str(model.side)}


def _describe(fp: str, standin: bool) -> str:
    kind = "the license-free stand-in" if standin else "not the stand-in (an official MANO file?)"
    return f"{fp}, {kind}"


def check_provenance(recorded: Any, model, where: str | Path) -> None:
    """Raise :class:`ManoMismatchError` when ``recorded`` names another model than ``model``.

    Parameters
    ----------
    recorded : dict or None
        The meta's :data:`PROVENANCE_KEY` value; ``None`` (real data) checks nothing.
    model : ManoModel
        The model of the recorded side, from the run's ``--mano-root``.
    where : path
        The meta file, for the message.

    Raises
    ------
    InputError
        ``recorded`` is not a mapping with a ``fingerprint`` string.
    ManoMismatchError
        The fingerprints differ.
    """
    if recorded is None:
        return
    if not isinstance(recorded, dict) or not isinstance(recorded.get("fingerprint"), str):
        raise InputError(where, f"{PROVENANCE_KEY!r} must be a mapping with a 'fingerprint' string")
    fp = model_fingerprint(model)
    if recorded["fingerprint"] == fp:
        return
    made = _describe(recorded["fingerprint"], bool(recorded.get("standin")))
    used = _describe(fp, fp == standin_fingerprint(model.side))
    raise ManoMismatchError(
        f"{where}: the data was made with the MANO model {made}, but the model in use "
        f"({model.path}) is {used}: pass the --mano-root the data was generated with (none "
        "for the stand-in)")
