"""MANO models and layers for the adapters, loaded once per (root, side) and reused.

Models come from :func:`hoprep.mano.mano_model` (``load_mano``'s cache is the only MANO
model cache); the layers built on them are cached here.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path


def mano_model(mano_root: str | Path | None, side: str):
    """The MANO model of ``side`` from ``mano_root`` (``None``: the license-free stand-in)."""
    from hoprep.mano import mano_model as model

    return model(mano_root, side)


@lru_cache(maxsize=32)
def _layer(root: str, side: str, use_pca: bool, flat_hand_mean: bool, center_idx: int | None):
    from hoprep.mano import ManoLayer, load_mano

    return ManoLayer(load_mano(Path(root), side=side), use_pca=use_pca, ncomps=45,
                     flat_hand_mean=flat_hand_mean, center_idx=center_idx)


def mano_layer(mano_root: str | Path | None, side: str, *, use_pca: bool, flat_hand_mean: bool,
               center_idx: int | None = None):
    """A cached :class:`hoprep.mano.ManoLayer` (45 PCA components when ``use_pca``)."""
    from hoprep.mano import resolve_mano_root

    return _layer(str(resolve_mano_root(mano_root)), side, use_pca, flat_hand_mean, center_idx)


def check_provenance(recorded, mano_root: str | Path | None, side: str, where: str | Path) -> None:
    """Stop (``ManoMismatchError``) when a meta's ``synth_mano`` names another MANO model than
    the one ``mano_root`` gives for ``side``; nothing to check when ``recorded`` is None."""
    from hoprep.mano.provenance import check_provenance as check

    if recorded is not None:
        check(recorded, mano_model(mano_root, side), where)
