"""Left-right swapped detections: told apart by the body, joined by association, undone by reconstruction."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mvdhpe.io.keypoints2d import Detections2D
from mvdhpe.reconstruction.depth_constrained import ReconstructionConfig
from mvdhpe.reconstruction.session import reconstruct_detections
from mvdhpe.skeleton import COCO17, COCO17_MIRROR, MIRRORED_BELOW, body_chirality
from mvdhpe.synth.procedural import walking_people
from mvdhpe.triangulation import triangulate_dlt, triangulate_linear

MIRROR = list(COCO17_MIRROR)


@pytest.fixture
def people():
    return walking_people(3, 12, rng=np.random.default_rng(3)).joints  # (T, K, 17, 3)


def detections(rig, joints, rng, swapped=(), views_of=None, noise=1.0):
    """Per (camera, frame) keypoints of every person in order, ``swapped`` holding (frame, person, view)."""
    kps, labels = {}, {}
    for t in range(len(joints)):
        for v, cam in enumerate(rig):
            rows, ids = [], []
            for k in range(joints.shape[1]):
                if views_of is not None and v not in views_of.get(k, range(len(rig))):
                    continue
                uv = cam.project(joints[t, k]) + rng.normal(0, noise, (17, 2))
                kp = np.concatenate([uv, np.full((17, 1), 0.9)], axis=1)
                rows.append(kp[MIRROR] if (t, k, v) in swapped else kp)
                ids.append(k)
            kps[(cam.name, t)] = np.array(rows).reshape(-1, 17, 3)
            labels[(cam.name, t)] = np.array(ids, int)
    return Detections2D("coco17", kps), labels


def test_body_chirality_tells_a_mirror_image(people):
    c = body_chirality(people)
    assert (c > 0.5).all()
    assert (body_chirality(people[..., MIRROR, :]) < MIRRORED_BELOW).all()
    R = Rotation.from_euler("xyz", [40, -70, 120], degrees=True).as_matrix()
    assert np.allclose(body_chirality(people @ R.T + [1.0, 2.0, 3.0]), c)  # rigid motion keeps it
    assert (body_chirality(people * [-1, 1, 1]) < MIRRORED_BELOW).all()  # a mirrored world flips it
    no_nose = people.copy()
    no_nose[..., COCO17.index("nose"), :] = np.nan
    assert (body_chirality(no_nose) == 0).all()


def test_a_swapped_detection_joins_its_person_and_is_reported(rig, people, rng):
    from mvdhpe.association.geometric import associate_geometric

    det, truth = detections(rig, people[:1], rng, swapped={(0, 1, 2)})
    kps = [det.get(c.name, 0) for c in rig]
    labels, flips = associate_geometric(rig, kps, return_flips=True)
    lab, tru = np.concatenate(labels), np.concatenate([truth[(c.name, 0)] for c in rig])
    for g in np.unique(lab):  # each label holds one person, every person one label
        assert len(set(tru[lab == g])) == 1
    assert len(np.unique(lab)) == 3
    assert flips[2][list(truth[(rig[2].name, 0)]).index(1)]
    assert np.concatenate(flips).sum() == 1


def test_reconstruction_mirrors_swapped_views_back(rig, people, rng):
    swapped = {(t, 0, 1) for t in range(12)} | {(t, 2, 3) for t in range(0, 12, 2)}
    det, labels = detections(rig, people, rng, swapped=swapped)
    frames = np.arange(12)
    err = {}
    for orient in (True, False):
        est = reconstruct_detections(rig, frames, det, labels, ReconstructionConfig(mode="naive", fix_swaps=orient))
        err[orient] = np.nanmean(np.linalg.norm(est.joints - people, axis=-1), axis=(0, 2))  # per person, metres
    assert (err[True] < 1.2 * err[True][1]).all()  # as good as the person never swapped (6.8 mm)
    assert err[False][0] > 2 * err[True][0] and err[False][2] > 1.5 * err[True][2]  # measured 19.5, 13.2 mm
    clean = detections(rig, people, np.random.default_rng(0))
    with_, without = (reconstruct_detections(rig, frames, *clean, ReconstructionConfig(mode="naive", fix_swaps=o))
                      for o in (True, False))  # fmt: skip
    assert np.array_equal(with_.joints, without.joints, equal_nan=True)  # nothing mirrored by mistake


@pytest.mark.parametrize("view", [0, 1])
def test_a_person_seen_by_two_views_one_swapped_is_put_right(rig, people, rng, view):
    swapped = {(t, 1, view) for t in range(12)}
    det, labels = detections(rig, people, rng, swapped=swapped, views_of={1: (0, 1)})
    est = reconstruct_detections(rig, np.arange(12), det, labels, ReconstructionConfig(mode="naive"))
    wrist = COCO17.index("left_wrist")
    assert np.linalg.norm(est.joints[:, 1, wrist] - people[:, 1, wrist], axis=-1).max() < 0.03


def test_fast_triangulation_equals_the_dlt_for_consistent_views(rig, people):
    P = np.stack([np.hstack([c.pose.R, c.pose.t[:, None]]) for c in rig])
    X = people.reshape(-1, 3)
    x = np.stack([c.color.normalize(c.project(X)) for c in rig], axis=1)  # (Q, V, 2)
    w = np.ones(x.shape[:2])
    w[::3, 1:] = 0.0  # one view only: no point
    got = triangulate_linear(P, x, w)
    assert np.isnan(got[::3]).all()
    keep = np.ones(len(X), bool)
    keep[::3] = False
    assert np.abs(got[keep] - X[keep]).max() < 1e-9
    assert np.abs(got[keep] - triangulate_dlt(P, x, w)[keep]).max() < 1e-9


@pytest.mark.parametrize("view", [0, 1])
def test_a_swap_the_images_cannot_tell_is_put_right_by_the_build(rig, people, view):
    """Two cameras 1 m apart side by side, 3 px noise: a mirrored view reprojects nearly as well (its
    left-right shift runs along the epipolar lines) but triangulates shoulders and hips a metre apart."""
    from mvdhpe.camera import Camera
    from mvdhpe.synth.procedural import look_at

    c0, target = rig[0], np.array([0, 0, 1.0])
    side = np.cross(c0.center - target, [0, 0, 1.0])
    twin = Camera("twin", c0.color, look_at(c0.center + side / np.linalg.norm(side), target), c0.depth,
                  c0.depth_to_color)  # fmt: skip
    pair = [c0.with_pose(look_at(c0.center, target)), twin]
    err = []
    for swapped in (set(), {(t, 0, view) for t in range(12)}):
        det, labels = detections(pair, people[:, :1], np.random.default_rng(1), swapped=swapped, noise=3.0)
        est = reconstruct_detections(pair, np.arange(12), det, labels, ReconstructionConfig(mode="naive"))
        err.append(np.nanmedian(np.linalg.norm(est.joints[:, 0] - people[:, 0], axis=-1)))
    assert err[1] < 1.15 * err[0]  # measured 58 / 56 against 56 mm; by the images alone 82 / 76 mm


def test_view_sets_triangulated_and_judged_at_once_equal_one_set_at_a_time(rig, people, rng):
    """Every pair and every leave-one-out set of views in one solve, as the swap search uses them:
    the same points and the same best pair as triangulating and judging them one by one."""
    from mvdhpe.observations import observations_from_detections
    from mvdhpe.reconstruction.swaps import _Views

    det, labels = detections(rig, people, rng, swapped={(t, 0, 1) for t in range(12)}, noise=2.0)
    obs = observations_from_detections(list(rig), np.arange(12), det, labels, None, tuple(range(17)))
    P = np.stack([np.hstack([c.pose.R, c.pose.t[:, None]]) for c in rig])
    R, V = obs.weights.shape[0] * obs.weights.shape[1], len(rig)
    views = _Views(list(rig), P, *(a.reshape((R,) + a.shape[2:]) for a in (obs.pixels, obs.normalized, obs.weights)))
    pairs = np.array([(a, b) for a in range(V) for b in range(a + 1, V)])
    X = views.triangulate_sets(pairs)
    for s, (a, b) in enumerate(pairs):
        assert np.array_equal(X[s], views.triangulate([a, b]), equal_nan=True)
    e_as, e_mir = views.core_errors(np.array(MIRROR))
    best = np.full(R, np.inf)  # the pair that agrees best, judged pair by pair
    want_as, want_mir = np.full((R, V), np.inf), np.full((R, V), np.inf)
    for s, (a, b) in enumerate(pairs):
        fit = np.maximum(views.error(a, X[s]), views.error(b, X[s]))
        take = fit < best
        best[take] = fit[take]
        for v in set(range(V)) - {a, b}:
            want_as[take, v], want_mir[take, v] = views.error(v, X[s])[take], views.error(v, X[s], MIRROR)[take]
        want_as[take, a] = want_as[take, b] = want_mir[take, a] = want_mir[take, b] = np.inf
    assert np.array_equal(e_as, want_as) and np.array_equal(e_mir, want_mir)
    person0 = np.arange(0, R, people.shape[1])  # rows are (frame, person)
    judged = np.isfinite(e_as[person0, 1])  # view 1 not in the reference pair
    assert judged.sum() >= 6 and (e_mir[person0, 1][judged] < e_as[person0, 1][judged]).all()  # fits mirrored
