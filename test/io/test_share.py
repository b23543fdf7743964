"""io/share.py without an install: names as given win, the source tree of an editable install is the
last place looked, and a name found nowhere is one FileNotFoundError line naming where it looked."""

from __future__ import annotations

from pathlib import Path

import pytest

from marsupial_deploy_ros.io import share
from marsupial_deploy_ros.io.share import Resource, find

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def not_installed(monkeypatch, tmp_path):
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(tmp_path / "empty_prefix"))
    monkeypatch.chdir(tmp_path)
    assert share.share_directory() is None


def test_source_tree_is_the_fallback(not_installed):
    data = ROOT / "marsupial_deploy_ros" / "data"
    assert find("demo_synthetic.mcap", Resource.RECORDING) == data / "demo_synthetic.mcap"
    assert find("subt_alpha_r1", Resource.RECORDING) == data / "subt_alpha_r1.mcap"
    assert find("subt_alpha_team.yaml", Resource.SCENARIO) == ROOT / "config/scenarios/subt_alpha_team.yaml"
    assert find("simulator", Resource.CONFIG) == ROOT / "config/simulator.yaml"
    assert find("marsupial_deploy", Resource.LAUNCH) == ROOT / "launch/marsupial_deploy.launch.py"


def test_paths_as_given_win(not_installed, tmp_path):
    mine = tmp_path / "demo_synthetic.mcap"
    mine.write_bytes(b"x")
    assert find("demo_synthetic.mcap", Resource.RECORDING) == Path("demo_synthetic.mcap")
    assert find(mine, Resource.RECORDING) == mine
    bag_dir = tmp_path / "bag"
    bag_dir.mkdir()
    assert find("bag", Resource.RECORDING) == Path("bag")


def test_not_found_is_one_line_naming_the_places(not_installed, tmp_path):
    with pytest.raises(FileNotFoundError) as exc:
        find("nowhere.mcap", Resource.RECORDING)
    text = str(exc.value)
    assert "\n" not in text and text.startswith("nowhere.mcap: no such file")
    assert str(ROOT / "marsupial_deploy_ros" / "data") in text
    with pytest.raises(FileNotFoundError, match=r"no such file here$"):
        find(tmp_path / "absolute.mcap", Resource.RECORDING)  # absolute: never searched elsewhere
    with pytest.raises(FileNotFoundError):
        find("", Resource.SCENARIO)


def test_prefix_path_index_is_read_like_ament_index(monkeypatch, tmp_path):
    first, second = tmp_path / "a", tmp_path / "b"
    for prefix in (first, second):
        marker = prefix / "share" / "ament_index" / "resource_index" / "packages" / share.PACKAGE
        marker.parent.mkdir(parents=True)
        marker.write_text("")
    monkeypatch.setenv("AMENT_PREFIX_PATH", f"{tmp_path / 'none'}:{first}:{second}")
    assert share._share_from_prefix_path() == first / "share" / share.PACKAGE  # first prefix wins


def test_planner_parameters_take_installed_names(not_installed):
    """`scenario` and `prior_recording` given as names (the working directory has neither)."""
    from marsupial_deploy_ros.mission.config import config_from_parameters

    config = config_from_parameters({"scenario": "demo_synthetic"})
    assert Path(config.scenario_path) == ROOT / "config" / "scenarios" / "demo_synthetic.yaml"
    assert config.carrier_ids == ("c0", "c1", "c2")
    fitted = config_from_parameters(
        {"carrier_ids": ["c0"], "passengers": [1], "num_stages": 10, "prior_recording": "demo_synthetic.mcap"}
    )
    assert Path(fitted.prior_recording) == ROOT / "marsupial_deploy_ros" / "data" / "demo_synthetic.mcap"
    with pytest.raises(Exception, match="scenario"):  # a name found nowhere is the parameter's own error
        config_from_parameters({"scenario": "no_such_scenario"})
