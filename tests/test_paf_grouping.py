import numpy as np

from mvdhpe.io.paf_grouping import BODY25_PAF_PAIRS, group_body25


def test_two_people_are_separated_by_affinities(rng):
    people = rng.uniform(0, 1000, (2, 25, 2))
    people[1] += 2000  # far apart
    cands = [np.column_stack([people[:, j], [0.9, 0.8]]) for j in range(25)]
    cands[4] = cands[4][:1]  # person 1 lacks a right wrist
    pafs = []
    for a, b in BODY25_PAF_PAIRS:
        m = np.full((len(cands[a]), len(cands[b])), 0.02)
        for i in range(min(len(cands[a]), len(cands[b]))):
            m[i, i] = 0.9
        pafs.append(m)
    persons = group_body25(cands, pafs)
    assert persons.shape == (2, 25, 3)
    order = np.argsort(persons[:, 1, 0])
    np.testing.assert_allclose(persons[order[0], :, :2], people[0], atol=1e-9)
    assert np.isnan(persons[order[1], 4, 0]) and persons[order[1], 4, 2] == 0
    np.testing.assert_allclose(persons[order[1], 5:, :2], people[1, 5:], atol=1e-9)


def test_fragments_below_min_joints_are_dropped():
    cands = [np.zeros((0, 3)) for _ in range(25)]
    cands[1], cands[8] = np.array([[10.0, 10, 0.9]]), np.array([[10.0, 50, 0.9]])
    pafs = [np.zeros((len(cands[a]), len(cands[b]))) for a, b in BODY25_PAF_PAIRS]
    pafs[0][:] = 0.9
    assert group_body25(cands, pafs).shape == (0, 25, 3)
