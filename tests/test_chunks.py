"""Long recordings: the geometric association and reconstruction in chunks, in worker processes,
resumed from the last finished chunk; the same results whatever the chunking and the workers."""

import json

import numpy as np
import pytest

import mvdhpe.association.geometric as geometric
import mvdhpe.reconstruction.session as recon
from mvdhpe.association.session import associate_with_cameras
from mvdhpe.cli import main
from mvdhpe.io.partial import PartialResults, chunk_spans
from mvdhpe.io.session import load_session
from mvdhpe.pipeline import PARTIAL
from mvdhpe.reconstruction.session import mode_config, reconstruct


@pytest.fixture(scope="module")
def office(office_small):
    """The 24-frame office with its detections loaded, its true cameras and its true-id labels."""
    session = load_session(office_small)
    session.load_keypoints_cached()
    return session, session.load_gt_cameras()


@pytest.fixture(scope="module")
def whole_labels(office):
    session, cams = office
    return associate_with_cameras(session, cams).labels


def same_labels(a, b) -> bool:
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


def test_chunk_spans_cover_every_item_once():
    assert chunk_spans(7, 3) == [slice(0, 3), slice(3, 6), slice(6, 7)]
    assert chunk_spans(6, 3) == [slice(0, 3), slice(3, 6)]
    assert chunk_spans(0, 3) == []


def test_reassociation_in_chunks_and_workers_gives_the_same_tracks(office, whole_labels, tmp_path, monkeypatch):
    session, cams = office
    monkeypatch.setattr(geometric, "CHUNK_FRAMES", 5)
    monkeypatch.setattr(geometric, "MIN_FRAMES_PER_WORKER", 4)  # worker processes even for 24 frame-sets
    partial = PartialResults(tmp_path / "chunks")
    labels = associate_with_cameras(session, cams, workers=2, partial=partial).labels
    assert same_labels(labels, whole_labels)
    assert partial.finished(".json") == 5  # 24 frame-sets in chunks of 5
    assert len({int(i) for ids in labels.values() for i in ids if i >= 0}) == 4  # the 4 people, tracked throughout


def test_an_interrupted_reassociation_resumes_from_its_last_chunk(office, whole_labels, tmp_path, monkeypatch):
    session, cams = office
    monkeypatch.setattr(geometric, "CHUNK_FRAMES", 5)
    partial = PartialResults(tmp_path / "chunks")
    associate_with_cameras(session, cams, partial=partial)
    for i in (3, 4):  # as if the run had been killed after its third chunk
        partial.path(i, ".json").unlink()
    calls = []
    real = geometric._associate
    monkeypatch.setattr(geometric, "_associate", lambda ctx, kp: calls.append(1) or real(ctx, kp))
    labels = associate_with_cameras(session, cams, partial=partial).labels
    assert len(calls) == 24 - 15  # only the frame-sets of the lost chunks
    assert same_labels(labels, whole_labels)


def test_a_tracker_state_survives_its_json_round_trip(office):
    session, cams = office
    coco = session.load_keypoints_cached().to_skeleton("coco17")
    a = geometric.GeometricTracker(cams)
    for f in session.frames[:10]:
        a.step([coco.get(c.name, f) for c in cams])
    b = geometric.GeometricTracker(cams)
    b.restore(json.loads(json.dumps(a.state())))
    for f in session.frames[10:]:
        kp = [coco.get(c.name, f) for c in cams]
        assert all(np.array_equal(x, y) for x, y in zip(a.step(kp), b.step(kp), strict=True))


def test_reconstruction_in_chunks_is_the_same_with_any_number_of_workers(office, whole_labels, tmp_path, monkeypatch):
    session, cams = office
    whole = reconstruct(session, whole_labels, cams, mode_config("selected"))
    monkeypatch.setattr(recon, "CHUNK_FRAMES", 8)
    monkeypatch.setattr(recon, "CHUNK_MARGIN", 3)
    one = reconstruct(session, whole_labels, cams, mode_config("selected"))
    two = reconstruct(session, whole_labels, cams, mode_config("selected"), workers=2)
    assert one == two
    assert np.array_equal(one.frames, whole.frames)
    moved = []
    for f in whole.frames:  # the same persons in every frame-set, nearly every joint where one pass puts it
        (ids_a, xa), (ids_b, xb) = whole.frame(int(f)), one.frame(int(f))
        assert np.array_equal(ids_a, ids_b)
        moved.append(np.linalg.norm(xa - xb, axis=-1).ravel())
    moved = np.concatenate(moved)
    assert np.isfinite(moved).mean() > 0.9
    assert np.nanmean(moved > 0.01) < 0.03  # chunks of 8 and margins of 3 here; 250 and 10 by default


def test_an_interrupted_reconstruction_resumes_from_its_finished_chunks(office, whole_labels, tmp_path, monkeypatch):
    session, cams = office
    monkeypatch.setattr(recon, "CHUNK_FRAMES", 8)
    partial = PartialResults(tmp_path / "chunks")
    first = reconstruct(session, whole_labels, cams, mode_config("selected"), partial=partial)
    assert partial.finished(".npz") == 3
    partial.path(2, ".npz").unlink()
    calls = []
    real = recon._reconstruct_chunk
    monkeypatch.setattr(recon, "_reconstruct_chunk", lambda work, i: calls.append(i) or real(work, i))
    assert reconstruct(session, whole_labels, cams, mode_config("selected"), partial=partial) == first
    assert calls == [2]


def test_a_run_leaves_no_chunks_and_drops_those_of_other_inputs(office_small, tmp_path, monkeypatch):
    out = tmp_path / "out"
    stale = out / PARTIAL / "reconstruct" / "0123456789abcdef"
    stale.mkdir(parents=True)
    (stale / "chunk_00000.npz").write_bytes(b"from other inputs")
    monkeypatch.setattr(recon, "CHUNK_FRAMES", 10)
    assert main(["-q", "run", str(office_small), "--out", str(out), "--workers", "2"]) == 0
    assert not (out / PARTIAL).exists()
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["pcp.average"] > 95


def test_bench_scale_measures_every_stage_of_a_fresh_run(office_small, tmp_path):
    from mvdhpe.bench.scale import CHAIN, bench_scale

    (tmp_path / "sessions").mkdir()
    (tmp_path / "sessions" / "office-small-seed0-24").symlink_to(office_small)
    res = bench_scale(tmp_path, lengths=(24,), worker_counts=(1,))
    (row,) = res["rows"]
    assert set(CHAIN) <= set(row["stages_s"]) and all(v > 0 for v in row["stages_s"].values())
    assert row["chain_fps"] == pytest.approx(24 / sum(row["stages_s"][s] for s in CHAIN))
    assert 50 < row["peak_mb"] < 2000 and row["metrics"]["pcp.average"] > 95
    md = (tmp_path / "scale.md").read_text()
    assert "| 24 | 1 |" in md and json.loads((tmp_path / "scale.json").read_text())["rows"][0]["frames"] == 24


def _first_detections(session, frame):
    """In a worker: whether the session's detections of one frame are memory-mapped, and their keypoints."""
    kp = session.load_keypoints_cached().keypoints[(session.cameras[0].name, frame)]
    return isinstance(kp, np.memmap), np.array(kp)


def test_workers_map_the_detections_from_files_that_are_gone_afterwards(office, tmp_path, monkeypatch):
    import tempfile

    from mvdhpe.parallel import ordered_map

    session, _ = office
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    frames = list(session.frames[:8])
    found = list(ordered_map(_first_detections, frames, 2, recon._identity, (session,), min_items_per_worker=1))
    assert all(mapped for mapped, _ in found)  # shared through the page cache, not pickled to each worker
    for f, (_, kp) in zip(frames, found, strict=True):
        np.testing.assert_array_equal(kp, session.load_keypoints_cached().keypoints[(session.cameras[0].name, f)])
    assert list(tmp_path.iterdir()) == []
