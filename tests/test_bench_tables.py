"""The paper-table benchmarks' plumbing on a short simulated recording (true cameras: no calibration)."""

import pytest

from mvdhpe.bench.tables import (
    Row,
    pcp_markdown,
    run_rows,
    subset_rows,
    subset_summaries,
    subset_summary,
    table3_rows,
    with_cameras,
)
from mvdhpe.io.session import load_session


@pytest.fixture(scope="module")
def office(office_small):
    """The first 8 frames of the tests' simulated office."""
    session = load_session(office_small)
    return session.subset(session.frames[:8])


def test_rows_score_every_method_on_the_same_people(office):
    rows = (Row("plain", "true", "plain"), Row("ours", "true"), Row("ours, 3 cameras", "true", n_cameras=3))
    out = run_rows(office, office.load_gt_detection_ids(), rows)
    assert list(out) == [r.name for r in rows]
    assert [out[r.name]["cameras"] for r in rows] == [len(office.cameras), len(office.cameras), 3]
    for r in out.values():
        assert r["pcp.average"] > 85.0 and 0 < r["mpjpe_mm"] < 80.0
        assert set(r["pcp.per_actor"]) == {str(k) for k in office.load_gt_poses().ids.ravel() if k >= 0}
    md = pcp_markdown("office", out)
    assert md.count("\n| ") == 4 and "| ours, 3 cameras | 3 |" in md
    half = run_rows(office.subset(office.frames[:4]), office.load_gt_detection_ids(), rows[1:2])["ours"]
    assert half["pcp.average"] > 85.0  # scored on its own frames, not on every true frame (then about half)


def test_camera_subsets_and_ablation_rows(office):
    assert [c.name for c in with_cameras(office, 2).cameras] == [c.name for c in office.cameras[:2]]
    assert with_cameras(office, None) is office
    half = office.subset(office.frames[:4])  # a camera subset of a frame subset keeps its detections
    assert with_cameras(half, 2).load_keypoints() is half.load_keypoints()
    names = [r.name for r in table3_rows(6)]
    assert names[-10:-6] == [f"mvdhpe, {n} cameras" for n in (5, 4, 3, 2)] and len(set(names)) == len(names)
    assert names[-6:-4] == [f"mvdhpe, {n} cameras, causal (earlier frames, skeleton fit)" for n in (3, 2)]
    assert names[-4:-2] == [f"mvdhpe, {n} cameras, offline (tracks, skeleton fit)" for n in (3, 2)]
    assert names[-2:] == ["mvdhpe + pictorial structure", "mvdhpe + pictorial structure, 3 cameras"]
    assert "mvdhpe + pictorial structure, 3 cameras" not in [r.name for r in table3_rows(3)]


def test_every_camera_pair_is_a_row_calibrated_from_its_own_views(office):
    rows = subset_rows(4, 2)
    pairs = ["cameras 0+1", "cameras 0+2", "cameras 0+3", "cameras 1+2", "cameras 1+3", "cameras 2+3"]
    assert [r.name for r in rows] == [n + s for n in pairs for s in ("", ", causal", ", offline")]
    assert [c.name for c in with_cameras(office, None, (1, 3)).cameras] == [office.cameras[i].name for i in (1, 3)]
    true = run_rows(office, {}, subset_rows(4, 2, cameras="true")[6:9])
    assert true["cameras 0+3"]["calibration"] == "true cameras" and true["cameras 0+3"]["cameras"] == 2
    assert true["cameras 0+3"]["pcp.average"] > 50.0
    for kind in ("causal", "offline"):
        assert true[f"cameras 0+3, {kind}"]["pcp.average"] >= true["cameras 0+3"]["pcp.average"]
    both = subset_summaries(true)
    assert both["offline"]["rows"] == both["causal"]["rows"] == both["per_frame"]["rows"] == 1
    assert both["per_frame"]["pcp.mean"] == true["cameras 0+3"]["pcp.average"]
    assert both["causal"]["pcp.mean"] == true["cameras 0+3, causal"]["pcp.average"]
    seen = true["cameras 0+3"]["pcp.in_view"]  # the true joints inside camera 0's or 3's picture
    assert true["cameras 0+3"]["pcp.average"] <= seen <= 100.0 and both["per_frame"]["pcp.in_view.mean"] == seen
    out = run_rows(office, {}, (rows[6],))  # associated by appearance between its two cameras, then calibrated
    r = out["cameras 0+3"]
    assert r["cameras"] == 2 and r["calibration"] in ("ok", "doubtful", "failed") and r["pcp.average"] >= 0
    assert "camera.rotation_deg_mean" in r
    rows_out = {"a": {**r, "calibration": "failed", "pcp.average": 40.0},
                "b": {**r, "calibration": "ok", "pcp.average": 90.0, "camera.rotation_deg_mean": 3.0}}  # fmt: skip
    summary = subset_summary(rows_out)
    assert summary["calibration_failed"] == 1 and summary["pcp.max"] == 90.0 and summary["rows"] == 2
    assert summary["calibration_silently_wrong"] == 1  # 3 degrees off, every check ok
    assert "| a (self-checks: failed) | 2 |" in pcp_markdown("pairs", rows_out)


def test_similarity_alignment_undoes_scale_rotation_and_shift(office):
    import numpy as np
    from scipy.spatial.transform import Rotation

    from mvdhpe.bench.common import similarity_aligned
    from mvdhpe.camera import Pose
    from mvdhpe.poses import Poses3D

    gt_cams, truth = office.load_gt_cameras(), office.load_gt_poses()
    warp = Pose(Rotation.from_euler("xyz", [10, -20, 30], degrees=True).as_matrix(), np.array([0.5, -1.0, 2.0]))
    s = 0.8  # a world 0.8 times too small, turned and moved
    cams = [c.with_pose(Pose(c.pose.R @ warp.R.T, s * (c.pose.t - c.pose.R @ warp.R.T @ warp.t))) for c in gt_cams]
    assert np.allclose(cams[1].center, s * warp.apply(gt_cams[1].center))
    moved = Poses3D(truth.frames, truth.ids, s * warp.apply(truth.joints), truth.skeleton)
    back = similarity_aligned(moved, cams, gt_cams)
    assert np.nanmax(np.abs(back.joints - truth.joints)) < 1e-6


def test_camera_subsets_command_writes_each_set_and_what_its_fields_of_view_allow(office_small, tmp_path, capsys):
    import json

    from mvdhpe.cli import main

    out = tmp_path / "subsets"
    args = "bench camera-subsets --preset office --cameras 3 --true-cameras".split() + ["--session", str(office_small)]
    assert main(["-q", *args, "--out", str(out)]) == 0
    md = (out / "office-3-cameras-true.md").read_text()
    res = json.loads((out / "office-3-cameras-true.json").read_text())["office"]
    assert len(res["rows"]) == 4 * 3 and md.count("\n| cameras ") == 4 * 3  # 4 triples, each 3 ways
    seen = [r["pcp.in_view"] for r in res["rows"].values()]
    assert all(r["pcp.average"] <= r["pcp.in_view"] <= 100.0 for r in res["rows"].values())
    summary = res["summary"]["per_frame"]
    assert summary["pcp.in_view.min"] == min(seen) and "what the fields of view allow" in md
    assert "smoothed over 0.3 s" in md and "written:" in capsys.readouterr().out
