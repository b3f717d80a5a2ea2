"""The Ray engine gives the local engine's results; ``mvdhpe batch`` runs many sessions and lists them."""

import json

import pytest

from mvdhpe.cli import main
from mvdhpe.errors import InputError
from mvdhpe.parallel import Engine
from mvdhpe.poses import load_poses


def test_engines_are_named_and_an_address_needs_ray():
    with pytest.raises(InputError, match="engines are local, ray"):
        Engine("spark")
    with pytest.raises(InputError, match="for the ray engine"):
        Engine("local", "auto")


def test_an_unreachable_cluster_is_named_at_once_and_nothing_is_written(office_small, tmp_path, capsys):
    pytest.importorskip("ray")
    out = tmp_path / "out"
    assert main(["run", str(office_small), "--out", str(out), "--engine", "ray", "--address", "127.0.0.1:1"]) == 2
    assert "cannot reach the Ray cluster at '127.0.0.1:1'" in capsys.readouterr().err
    assert not out.exists()


def test_a_batch_on_ray_equals_local_runs_and_lists_every_session(office_small, office_run, tmp_path, capsys):
    pytest.importorskip("ray")
    local = office_run
    out = tmp_path / "batch"
    missing = tmp_path / "no-such-session"
    code = main(["batch", str(office_small), str(missing), str(office_small), "--out", str(out), "--engine", "ray"])
    assert code == 2  # one session could not be read; the others ran
    printed = capsys.readouterr().out
    assert "2 of 3 sessions done" in printed and "no-such-session: failed" in printed
    for name in ("office", "office-2"):
        for file in ("associations.json", "associations_appearance.json", "calibration.toml"):
            assert (out / name / file).read_text() == (local / file).read_text()
        assert load_poses(out / name / "poses3d.npz") == load_poses(local / "poses3d.npz")
    rows = json.loads((out / "batch.json").read_text())
    assert [r["status"] for r in rows] == ["ok", "failed", "ok"]
    assert rows[0]["frames"] == 24 and rows[0]["persons"] == 4 and rows[0]["metrics"]["pcp.average"] > 95
    assert "cameras.toml" in rows[1]["error"] and rows[1]["exit_status"] == 2
    page = (out / "index.html").read_text()
    assert 'href="office/report.html"' in page and 'href="office-2/report.html"' in page
    assert "no-such-session" in page and "2 of 3 sessions done" in page


def test_every_core_means_at_most_one_worker_per_gib_of_memory(monkeypatch):
    import mvdhpe.parallel as parallel

    monkeypatch.setattr(parallel, "available_cores", lambda: 64)
    pages = {"SC_PAGE_SIZE": 4096, "SC_PHYS_PAGES": 3 * (1 << 30) // 4096}  # a 3 GiB machine
    monkeypatch.setattr(parallel.os, "sysconf", lambda name: pages[name])
    assert parallel.worker_count(0) == 3 and parallel.worker_count(None) == 3
    assert parallel.worker_count(5) == 5  # a count given is taken as it is


def test_ordered_map_keeps_the_order_with_few_chunks_in_flight(monkeypatch):
    import mvdhpe.parallel as parallel

    submitted, taken = [], []

    def submit(part):
        assert len(submitted) - len(taken) < 3  # never more than `ahead` tasks waiting to be yielded
        submitted.append(part)
        return part

    def result(part):
        taken.append(part)
        return [2 * x for x in part]

    chunks = [list(range(i, i + 4)) for i in range(0, 40, 4)]
    assert list(parallel._windowed(submit, result, iter(chunks), 3)) == [2 * x for x in range(40)]
    monkeypatch.setattr(parallel, "CHUNKS_AHEAD", 1)
    items = list(range(-10, 50))
    assert list(parallel.ordered_map(max, items, 2, int)) == [max(0, x) for x in items]  # max(int(), x) in workers
