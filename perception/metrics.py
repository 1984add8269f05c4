"""Perception metrics, in numpy: FG-ARI, Hungarian slot matching, class accuracy, track consistency, MSE.

Ground-truth instance masks follow the envs' convention: an id per pixel, ``-1`` background, sprite
indices ≥ 0 and ``-2`` for the agent (a foreground object like any other for segmentation).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment

BACKGROUND = -1


def adjusted_rand_index(true: np.ndarray, pred: np.ndarray) -> float:
    """ARI of two flat labelings (Hubert & Arabie 1985), from their contingency table.

    When both labelings are trivial (one cluster each, or every point its own) the expected and
    maximal indices coincide; that is perfect agreement, 1.0, as in scikit-learn.
    """
    true, pred = np.asarray(true).ravel(), np.asarray(pred).ravel()
    if true.size != pred.size:
        raise ValueError(f"labelings differ in size: {true.size} vs {pred.size}")
    n = true.size
    if n <= 1:
        return 1.0
    _, ti = np.unique(true, return_inverse=True)
    _, pi = np.unique(pred, return_inverse=True)
    table = np.zeros((ti.max() + 1, pi.max() + 1), np.int64)
    np.add.at(table, (ti, pi), 1)

    def pairs(x: np.ndarray) -> float:
        x = x.astype(np.float64)
        return float((x * (x - 1) / 2).sum())

    index = pairs(table)
    a, b = pairs(table.sum(1)), pairs(table.sum(0))
    expected = a * b / (n * (n - 1) / 2)
    maximum = (a + b) / 2
    if maximum == expected:
        return 1.0
    return (index - expected) / (maximum - expected)


def fg_ari(gt: np.ndarray, pred: np.ndarray, background: int = BACKGROUND) -> float:
    """Foreground ARI (Greff et al. 2019; Locatello et al. 2020): the ARI over pixels that are not background.

    ``gt`` and ``pred`` are ``[B, H, W]`` (or ``[H, W]``) id maps; ``pred`` is usually the argmax slot.
    The mean over the images that have any foreground; NaN when none has.
    """
    gt, pred = np.asarray(gt), np.asarray(pred)
    if gt.shape != pred.shape:
        raise ValueError(f"masks differ in shape: {gt.shape} vs {pred.shape}")
    if gt.ndim == 2:
        gt, pred = gt[None], pred[None]
    scores = [
        adjusted_rand_index(g[g != background], p[g != background]) for g, p in zip(gt, pred) if (g != background).any()
    ]
    return float(np.mean(scores)) if scores else float("nan")


def object_ids(gt: np.ndarray, background: int = BACKGROUND) -> list[int]:
    """The ground-truth object ids present in one id map, background excluded."""
    return [int(i) for i in np.unique(gt) if i != background]


def iou_matrix(slot_masks: np.ndarray, gt: np.ndarray, ids: Sequence[int]) -> np.ndarray:
    """``[K, G]`` IoU of each predicted slot mask (``[K, H, W]``, bool) with each ground-truth object."""
    slot_masks = np.asarray(slot_masks, bool).reshape(len(slot_masks), -1)
    objs = np.stack([(gt == i).ravel() for i in ids]) if len(ids) else np.zeros((0, slot_masks.shape[1]), bool)
    inter = slot_masks.astype(np.int64) @ objs.T.astype(np.int64)
    union = slot_masks.sum(1)[:, None] + objs.sum(1)[None, :] - inter
    return np.where(union > 0, inter / np.maximum(union, 1), 0.0)


def match_slots(
    slot_masks: np.ndarray, gt: np.ndarray, background: int = BACKGROUND, min_iou: float = 0.0
) -> dict[int, int]:
    """Hungarian matching of slots to ground-truth objects by IoU: object id → slot index.

    One slot per object at most (``linear_sum_assignment`` maximising the total IoU); a pair whose
    IoU is not above ``min_iou`` is left unmatched, so an object no slot covers gets no slot.
    """
    ids = object_ids(gt, background)
    if not ids:
        return {}
    iou = iou_matrix(slot_masks, gt, ids)
    rows, cols = linear_sum_assignment(iou, maximize=True)
    return {ids[c]: int(r) for r, c in zip(rows, cols) if iou[r, c] > min_iou}


def hard_masks(soft: np.ndarray) -> np.ndarray:
    """``[K, H, W]`` probabilities → one-hot argmax masks (each pixel to its most responsible slot)."""
    k = soft.argmax(0)
    return np.arange(len(soft))[:, None, None] == k[None]


def class_accuracy(pred: np.ndarray, true: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Fraction of (selected) entries whose predicted class is the true one; NaN when none is selected."""
    pred, true = np.asarray(pred), np.asarray(true)
    sel = np.ones(pred.shape, bool) if mask is None else np.asarray(mask, bool)
    return float((pred[sel] == true[sel]).mean()) if sel.any() else float("nan")


def track_consistency(matches: Sequence[dict[int, int]]) -> float:
    """How well slots follow objects through an episode.

    ``matches[t]`` maps object id → matched slot at frame t. The score is the fraction of
    (object, frame) pairs whose slot is that object's most frequent slot over the episode: 1 when
    every object keeps one slot throughout, lower when identities swap. NaN without any pair.
    """
    per_object: dict[int, list[int]] = {}
    for m in matches:
        for obj, slot in m.items():
            per_object.setdefault(obj, []).append(slot)
    total = sum(len(v) for v in per_object.values())
    if total == 0:
        return float("nan")
    kept = sum(Counter(v).most_common(1)[0][1] for v in per_object.values())
    return kept / total


def reconstruction_mse(recon: np.ndarray, target: np.ndarray) -> float:
    """Mean squared error per pixel channel (images in the same range, here [0, 1])."""
    return float(np.mean((np.asarray(recon, np.float64) - np.asarray(target, np.float64)) ** 2))
