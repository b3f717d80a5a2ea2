"""Greedy grouping of OpenPose BODY_25 part candidates into persons with part-affinity scores.

This follows the bottom-up parsing of OpenPose (Cao et al., CVPR 2017, section 2.4): for
every limb type the candidate connections are taken in order of decreasing affinity, each
candidate joint used at most once per limb (a greedy bipartite matching); the limbs, taken
in OpenPose's order of the BODY_25 tree, then grow person subsets that share a joint;
subsets with too few joints or too low a mean affinity are dropped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: BODY_25 limbs in the order OpenPose writes their part-affinity fields.
BODY25_PAF_PAIRS = (
    (1, 8), (9, 10), (10, 11), (8, 9), (8, 12), (12, 13), (13, 14), (1, 2), (2, 3), (3, 4),
    (2, 17), (1, 5), (5, 6), (6, 7), (5, 18), (1, 0), (0, 15), (0, 16), (15, 17), (16, 18),
    (14, 19), (19, 20), (14, 21), (11, 22), (22, 23), (11, 24),
)  # fmt: skip
#: Shoulder-to-ear limbs that only confirm joints already reached by the tree.
_REDUNDANT = {(2, 17), (5, 18)}


@dataclass(frozen=True)
class GroupingConfig:
    """Thresholds of the greedy grouping.

    Attributes:
        min_affinity: connections with a part-affinity score below this are ignored.
        min_joints: persons with fewer joints are dropped.
        min_mean_score: persons whose mean (joint score + affinity) per joint is lower are dropped.
    """

    min_affinity: float = 0.05
    min_joints: int = 4
    min_mean_score: float = 0.3


def _limb_connections(paf: np.ndarray, min_affinity: float) -> list[tuple[int, int, float]]:
    """Greedy one-to-one matching of a limb's (na, nb) affinity matrix."""
    if paf.size == 0:
        return []
    order = np.argsort(-paf, axis=None, kind="stable")
    used_a, used_b, out = set(), set(), []
    for flat in order:
        i, j = divmod(int(flat), paf.shape[1])
        score = float(paf[i, j])
        if score < min_affinity:
            break
        if i not in used_a and j not in used_b:
            used_a.add(i)
            used_b.add(j)
            out.append((i, j, score))
    return out


def group_body25(
    candidates: list[np.ndarray], pafs: list[np.ndarray], config: GroupingConfig | None = None
) -> np.ndarray:
    """Group BODY_25 candidates of one image into persons.

    Args:
        candidates: 25 arrays (n_j, 3) of x, y, score per joint type.
        pafs: 26 arrays (n_a, n_b), the affinity between candidates of each limb in
            :data:`BODY25_PAF_PAIRS` order.
    Returns:
        (P, 25, 3) persons: x, y, score; NaN position and 0 score where a joint is missing.
    """
    cfg = config or GroupingConfig()
    subsets: list[np.ndarray] = []  # per person: 25 candidate indices (-1 none), then score, count
    for (a, b), paf in zip(BODY25_PAF_PAIRS, pafs, strict=True):
        for i, j, s in _limb_connections(paf, cfg.min_affinity):
            _attach(subsets, a, b, i, j, s, candidates, create=(a, b) not in _REDUNDANT)
    persons = []
    for sub in subsets:
        count = int(np.sum(sub[:25] >= 0))
        if count < cfg.min_joints or sub[25] / count < cfg.min_mean_score:
            continue
        person = np.zeros((25, 3))
        person[:, :2] = np.nan
        for joint in np.nonzero(sub[:25] >= 0)[0]:
            person[joint] = candidates[joint][int(sub[joint])]
        persons.append(person)
    return np.array(persons).reshape(-1, 25, 3)


def _attach(subsets, a, b, i, j, score, candidates, create: bool) -> None:
    found = [k for k, sub in enumerate(subsets) if sub[a] == i or sub[b] == j]
    if len(found) == 1:
        sub = subsets[found[0]]
        for joint, cand in ((a, i), (b, j)):
            if sub[joint] < 0:
                sub[joint] = cand
                sub[25] += candidates[joint][cand, 2]
        sub[25] += score
    elif len(found) == 2:
        s1, s2 = subsets[found[0]], subsets[found[1]]
        overlap = (s1[:25] >= 0) & (s2[:25] >= 0)
        if not overlap.any():
            s1[:25] += s2[:25] + 1
            s1[25] += s2[25] + score
            del subsets[found[1]]
        elif s1[b] < 0:
            s1[b] = j
            s1[25] += candidates[b][j, 2] + score
    elif not found and create:
        sub = np.full(26, -1.0)
        sub[a], sub[b] = i, j
        sub[25] = candidates[a][i, 2] + candidates[b][j, 2] + score
        subsets.append(sub)
