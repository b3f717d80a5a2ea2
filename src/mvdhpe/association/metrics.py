"""Association quality against true identities.

- Pairwise matching: over every pair of detections of the same frame in different views,
  a pair is truly matched when both show the same true person (detections of nobody,
  id -1, match nothing) and predicted matched when both got the same label. Precision,
  recall and F1 are over all frames' pairs.
- Id switches: for each true person, the label most of its detections got in a frame; a
  switch is counted when that label differs from the person's label in the previous frame
  it was labelled in (CLEAR-MOT style, per person); negative labels mean "no label".
"""

from __future__ import annotations

from collections import Counter

import numpy as np


def pair_counts(truth: np.ndarray, pred: np.ndarray, views: np.ndarray) -> tuple[int, int, int]:
    """(true positives, predicted positives, true pairs) over cross-view pairs of one frame."""
    iu, ju = np.triu_indices(len(truth), k=1)
    cross = views[iu] != views[ju]
    iu, ju = iu[cross], ju[cross]
    same_true = (truth[iu] == truth[ju]) & (truth[iu] >= 0)
    same_pred = pred[iu] == pred[ju]
    return int(np.sum(same_true & same_pred)), int(np.sum(same_pred)), int(np.sum(same_true))


def matching_scores(frames: list[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> dict[str, float]:
    """Pairwise precision, recall and F1 over frames of (true ids, predicted labels, views)."""
    tp = pp = tt = 0
    for truth, pred, views in frames:
        a, b, c = pair_counts(truth, pred, views)
        tp, pp, tt = tp + a, pp + b, tt + c
    precision = tp / pp if pp else 1.0
    recall = tp / tt if tt else 1.0
    f1 = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
    return {"matching.precision": precision, "matching.recall": recall, "matching.f1": f1, "matching.pairs": tt}


def id_switches(frames: list[tuple[np.ndarray, np.ndarray]]) -> int:
    """Id switches over a sequence of (true ids, predicted labels) per frame."""
    last: dict[int, int] = {}
    switches = 0
    for truth, pred in frames:
        for person in np.unique(truth[truth >= 0]):
            given = pred[(truth == person) & (pred >= 0)]
            if len(given) == 0:  # not labelled in this frame (for instance seen by one view only)
                continue
            label = Counter(given.tolist()).most_common(1)[0][0]
            if person in last and last[person] != label:
                switches += 1
            last[person] = label
    return switches
