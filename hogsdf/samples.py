"""The gSDF rules for turning one pair's stored samples into training points (numpy).

docs/sample-format.md#how-loaders-read-them: build 5 columns, always ``[x, y, z, hand_sdf, obj_sdf]`` (hand file:
``[pos | pos_other]``; object file: ``[xyz, pos_other, sdf]``); drop NaNs; keep rows with
``|hand_sdf| < 2`` and ``|obj_sdf| < 2``; draw half of each file's share from ``pos`` and half
from ``neg``, with replacement; label = column 0 of ``lab_*`` (hand file) or ``lab_*_other``
(object file), -1 where ``|hand_sdf| > clamp`` (normalised units). Then normalised -> camera
(``x / scale - offset``), an optional rotation, and the network frame
``(x - wrist) * recon_scale / 2`` (distances ``sdf / scale * recon_scale / 2``).
"""

from __future__ import annotations

import numpy as np

FILTER_DIST = 2.0


def filter_rows(arrays: dict, hand: bool, where: str = "") -> dict:
    """One mesh's samples as the gSDF 5-column tables, NaN and |sdf| >= 2 rows dropped.

    Parameters
    ----------
    arrays : dict
        The eight arrays of one mesh (``SampleStore.read(i)["hand"]`` or ``["obj"]``).
    hand : bool
        True for the hand file, False for the object file (decides the column order).
    where : str
        Names the pair in error messages.

    Returns
    -------
    dict ``{"pos": (rows (P, 5) float32, labels (P,) int8), "neg": (...)}``: rows are
    ``[x, y, z, hand_sdf, obj_sdf]`` (normalised), labels the coarse hand part.
    """
    out = {}
    for half in ("pos", "neg"):
        xyz_sdf = np.asarray(arrays[half], np.float32)
        other = np.asarray(arrays[f"{half}_other"], np.float32).reshape(-1, 1)
        if hand:
            table, lab = np.hstack([xyz_sdf, other]), np.asarray(arrays[f"lab_{half}"])[:, 0]
        else:
            table = np.hstack([xyz_sdf[:, :3], other, xyz_sdf[:, 3:4]])
            lab = np.asarray(arrays[f"lab_{half}_other"])[:, 0]
        keep = ~np.isnan(table).any(1)
        keep &= (np.abs(table[:, 3]) < FILTER_DIST) & (np.abs(table[:, 4]) < FILTER_DIST)
        if not keep.any():
            raise ValueError(f"{where}: no usable {'hand' if hand else 'object'} {half} samples")
        out[half] = (table[keep], lab[keep].astype(np.int8))
    return out


def draw(tables: dict, num: int, rng: np.random.Generator, clamp: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """Draw ``num`` rows, ``num // 2`` from ``pos`` and the rest from ``neg``, with replacement.

    Returns
    -------
    rows : (num, 5) float32, normalised frame and units.
    labels : (num,) int64, coarse hand part (0-5), -1 where ``|hand_sdf| > clamp``.
    """
    out_rows, out_lab = [], []
    for half, count in (("pos", num // 2), ("neg", num - num // 2)):
        table, lab = tables[half]
        pick = rng.integers(0, len(table), count)
        rows, labels = table[pick], lab[pick].astype(np.int64)
        labels[np.abs(rows[:, 3]) > clamp] = -1
        out_rows.append(rows)
        out_lab.append(labels)
    return np.vstack(out_rows), np.concatenate(out_lab)


def to_network(rows: np.ndarray, offset: np.ndarray, scale: np.ndarray, wrist: np.ndarray,
               recon_scale: float, rot: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Normalised rows (N, 5) -> network-frame points (N, 3) and distances (N, 2).

    Parameters
    ----------
    rows : (N, 5) ``[x, y, z, hand_sdf, obj_sdf]`` normalised.
    offset : (3,), scale : (1,) the pair's normalisation.
    wrist : (3,) camera-frame wrist (after ``rot``), metres.
    recon_scale : float
    rot : (3, 3) or None
        Rotation applied to the camera-frame points (augmentation).

    Returns
    -------
    points : (N, 3) float32, ``(x_cam - wrist) * recon_scale / 2``.
    sdf : (N, 2) float32, ``[hand, obj]`` in the same units, negative inside.
    """
    s = float(np.asarray(scale).reshape(-1)[0])
    xyz = rows[:, :3].astype(np.float64) / s - np.asarray(offset, np.float64).reshape(3)
    if rot is not None:
        xyz = xyz @ np.asarray(rot).T
    half = recon_scale / 2
    return ((xyz - wrist) * half).astype(np.float32), (rows[:, 3:5] / s * half).astype(np.float32)
