"""mvdhpe.toml: defaults round-trip, and every bad key or value is named."""

from __future__ import annotations

from dataclasses import replace

import pytest

from mvdhpe.cli import main
from mvdhpe.config import RunConfig, default_config_text, load_config, parse_config
from mvdhpe.errors import DataError, InputError

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib


def test_printed_defaults_are_the_defaults(tmp_path, capsys):
    assert parse_config(tomllib.loads(default_config_text())) == RunConfig()
    assert main(["config", "--out", str(tmp_path / "mvdhpe.toml")]) == 0
    assert load_config(tmp_path / "mvdhpe.toml") == RunConfig()
    assert main(["config", "--print-defaults"]) == 0
    printed = capsys.readouterr().out
    assert "[calibrate]" in printed and "tolerance_scale = 0.0  # pixel thresholds" in printed


def test_a_file_changes_only_its_keys(tmp_path):
    path = tmp_path / "mvdhpe.toml"
    path.write_text('seed = 3\n[reconstruct]\nmode = "naive"\n[calibrate]\ntolerance_scale = 2\n')
    cfg = load_config(path)
    assert cfg.workers == 0 and load_config(path).stage_settings("associate") == replace(cfg, workers=2).stage_settings(
        "associate"
    )  # the worker count is no part of a result's digest
    assert cfg.seed == 3 and cfg.reconstruct.mode == "naive" and cfg.calibrate.tolerance_scale == 2.0
    assert cfg.calibrate.icp and cfg.detect == RunConfig().detect
    assert cfg.stage_settings("reconstruct") == {
        "seed": 3,
        "mode": "naive",
        "smoothing": "none",
        "fix_swaps": True,
        "pictorial": False,
        "fill_gaps": 0,
        "track_gap": 0,
        "track_causal": False,
        "skeleton_fit": False,
    }


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[calibrate]\ntolerance_scal = 2\n", "unknown key [calibrate] tolerance_scal"),
        ("[reconstrct]\nmode = 'naive'\n", "unknown table [reconstrct]; did you mean 'reconstruct'?"),
        ("Seed = 3\n", "unknown key 'Seed'; did you mean 'seed'?"),
        ("[reconstruct]\nmode = 'fast'\n", "[reconstruct] mode must be one of selected, all_depth, naive"),
        ("[calibrate]\nicp = 'yes'\n", "[calibrate] icp must be bool"),
        ("[detect]\ninput_size = 512\n", "[detect] input_size must be list"),
        ("seed = 1.5\n", "seed must be int"),
        ("workers = -2\n", "workers must be between 0 and 1024"),
    ],
)
def test_bad_settings_name_the_key(tmp_path, text, message):
    path = tmp_path / "mvdhpe.toml"
    path.write_text(text)
    with pytest.raises(InputError, match=message.replace("[", r"\[").replace("]", r"\]")):
        load_config(path)


def test_unreadable_config_files(tmp_path, capsys):
    with pytest.raises(DataError, match="not found"):
        load_config(tmp_path / "none.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[calibrate\n")
    with pytest.raises(DataError, match="not valid TOML"):
        load_config(bad)
    assert main(["run", str(tmp_path), "--out", str(tmp_path / "out"), "--config", str(bad)]) == 2
    assert "not valid TOML" in capsys.readouterr().err and not (tmp_path / "out").exists()


def test_workers_on_the_command_line(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["run", str(tmp_path), "--out", str(tmp_path / "out"), "--workers", "-1"])
    assert "--workers: must be 0 (every core)" in capsys.readouterr().err
