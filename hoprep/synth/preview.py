"""Preview grids: images with their masks overlaid and projected 2-D joints, read back from disk.

Everything is read from the written files (not from memory), so the grid shows what a reader
of the dataset will see: if images, masks and annotations disagree, it is visible here.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from hoprep.io import write_bytes_atomic
from hoprep.safe_pickle import restricted_load
from hoprep.synth.render import encode_png

__all__ = ["overlay", "grid", "obman_preview", "dexycb_preview"]

# Parent of each of the 21 joints (wrist, thumb1-4, index1-4, middle1-4, ring1-4, pinky1-4).
_BONES = [(0, 1), (1, 2), (2, 3), (3, 4), (0, 5), (5, 6), (6, 7), (7, 8), (0, 9), (9, 10),
          (10, 11), (11, 12), (0, 13), (13, 14), (14, 15), (15, 16), (0, 17), (17, 18),
          (18, 19), (19, 20)]
_FINGER_BGR = [(0, 0, 255), (0, 165, 255), (0, 255, 255), (0, 255, 0), (255, 0, 0)]


def overlay(bgr: np.ndarray, hand_mask: np.ndarray, obj_mask: np.ndarray,
            joints_2d: np.ndarray | None, label: str = "") -> np.ndarray:
    """``bgr`` with the hand (green) and object (magenta) masks blended, joints and bones drawn."""
    img = bgr.astype(np.float32).copy()
    for mask, colour in ((hand_mask, (0, 255, 0)), (obj_mask, (255, 0, 255))):
        img[mask] = 0.55 * img[mask] + 0.45 * np.array(colour, np.float32)
    img = np.clip(img, 0, 255).astype(np.uint8)
    scale = max(1, int(round(img.shape[0] / 256)))
    if joints_2d is not None:
        pts = np.round(np.asarray(joints_2d, dtype=np.float64)).astype(int)
        for k, (a, b) in enumerate(_BONES):
            cv2.line(img, tuple(pts[a]), tuple(pts[b]), _FINGER_BGR[k // 4], scale, cv2.LINE_AA)
        for p in pts:
            cv2.circle(img, tuple(p), 2 * scale, (255, 255, 255), -1, cv2.LINE_AA)
    if label:
        cv2.putText(img, label, (4, 14 * scale), cv2.FONT_HERSHEY_SIMPLEX, 0.4 * scale,
                    (255, 255, 255), scale, cv2.LINE_AA)
    return img


def grid(tiles: list[np.ndarray], cols: int = 4) -> np.ndarray:
    """Tile equally sized BGR images into a grid (black where the last row is short)."""
    if not tiles:
        raise ValueError("no images to preview")
    h, w = tiles[0].shape[:2]
    rows = -(-len(tiles) // cols)
    out = np.zeros((rows * h, cols * w, 3), np.uint8)
    for i, t in enumerate(tiles):
        r, c = divmod(i, cols)
        out[r * h:(r + 1) * h, c * w:(c + 1) * w] = t
    return out


def obman_preview(root: str | Path, path: str | Path, count: int = 8) -> Path:
    """Write a PNG grid of the first ``count`` pairs (over splits) of an ObMan-layout root."""
    root = Path(root)
    tiles = []
    for split in ("train", "val", "test"):
        for meta_path in sorted((root / split / "meta").glob("*.pkl")):
            if len(tiles) >= count:
                break
            frame = meta_path.stem
            meta = restricted_load(meta_path)
            bgr = cv2.imread(str(root / split / "rgb" / f"{frame}.jpg"))
            segm = cv2.imread(str(root / split / "segm" / f"{frame}.png"))
            full = segm[:, :, 0]
            tiles.append(overlay(bgr, np.isin(full, (22, 24)), full == 100, meta["coords_2d"],
                                 f"{split}/{frame}"))
    write_bytes_atomic(path, encode_png(grid(tiles)))
    return Path(path)


def dexycb_preview(root: str | Path, path: str | Path, count: int = 8) -> Path:
    """Write a PNG grid (half resolution) of frames from the first sequences of a DexYCB root."""
    root = Path(root)
    tiles = []
    for label_path in sorted(root.glob("*-subject-*/*/*/labels_*.npz")):
        if len(tiles) >= count:
            break
        frame = label_path.stem.split("_")[1]
        if int(frame) % 4 != 3:   # late frames of each video: the hand is at the object
            continue
        lab = np.load(label_path)
        bgr = cv2.imread(str(label_path.parent / f"color_{frame}.jpg"))
        seg = lab["seg"]
        joints = lab["joint_2d"][0] if (lab["joint_2d"] >= 0).all() else None
        name = "/".join(label_path.parts[-4:-1])
        tile = overlay(bgr, seg == 255, (seg > 0) & (seg < 255), joints, name[-40:])
        tiles.append(cv2.resize(tile, (tile.shape[1] // 2, tile.shape[0] // 2),
                                interpolation=cv2.INTER_AREA))
    write_bytes_atomic(path, encode_png(grid(tiles, cols=4)))
    return Path(path)
