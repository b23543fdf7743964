"""An install puts the launch file, parameter files, scenarios and recordings in share/marsupial_deploy_ros
with the ament index marker, and io.share finds them by relative name there: through ament_index,
and without it by reading the AMENT_PREFIX_PATH index the same way. The wheel is built from the
repository's files alone (what a fresh clone has) and its data unpacked into a temporary prefix,
which is where pip or colcon put it."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from packaging_helpers import PACKAGE, ROOT, installed_data_files

from marsupial_deploy_ros.io import share
from marsupial_deploy_ros.io.share import Resource, find

pytestmark = pytest.mark.slow


def repository_files() -> list[str]:
    """Tracked and not-ignored files: what a clone of this tree holds."""
    listed = subprocess.run(
        ["git", "ls-files", "--cached", "--others", "--exclude-standard"],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    if listed.returncode != 0:
        pytest.skip("not a git checkout: cannot tell the repository's files from build output")
    out = listed.stdout.split("\n")
    return [f for f in out if f and (ROOT / f).is_file()]


@pytest.fixture(scope="module")
def prefix(tmp_path_factory) -> Path:
    """A prefix holding the data files of a wheel built from a copy of the repository."""
    work = tmp_path_factory.mktemp("install")
    source = work / "src"
    for name in repository_files():
        target = source / name
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes((ROOT / name).read_bytes())
    pip = [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q"]
    subprocess.run(
        [*pip, "-w", str(work), "."],
        cwd=source,
        check=True,
        capture_output=True,
    )
    (wheel,) = work.glob(f"{PACKAGE}-*.whl")
    root = work / "prefix"
    with zipfile.ZipFile(wheel) as archive:
        data = f"{wheel.name.split('-')[0]}-{wheel.name.split('-')[1]}.data/data/"
        for member in archive.namelist():
            if member.startswith(data) and not member.endswith("/"):
                target = root / member[len(data) :]
                target.parent.mkdir(parents=True, exist_ok=True)
                target.write_bytes(archive.read(member))
    return root


def test_every_data_file_is_installed(prefix):
    expected = installed_data_files()
    installed = {str(p.relative_to(prefix)) for p in prefix.rglob("*") if p.is_file()}
    assert set(expected) <= installed
    for relative, source in expected.items():
        assert (prefix / relative).read_bytes() == source.read_bytes(), relative
    for needed in (
        f"share/ament_index/resource_index/packages/{PACKAGE}",
        f"share/{PACKAGE}/package.xml",
        f"share/{PACKAGE}/launch/marsupial_deploy.launch.py",
        f"share/{PACKAGE}/config/replay.yaml",
        f"share/{PACKAGE}/config/scenarios/demo_synthetic.yaml",
        f"share/{PACKAGE}/data/demo_synthetic.mcap",
        f"share/{PACKAGE}/data/subt_alpha_team.mcap",
    ):
        assert needed in installed


@pytest.mark.parametrize("with_ament_index", [True, False])
def test_relative_names_resolve_to_the_installed_share(prefix, tmp_path, monkeypatch, with_ament_index):
    monkeypatch.setenv("AMENT_PREFIX_PATH", f"{tmp_path / 'other'}:{prefix}")
    monkeypatch.chdir(tmp_path)
    if not with_ament_index:
        monkeypatch.setitem(sys.modules, "ament_index_python.packages", None)  # import fails
    else:
        pytest.importorskip("ament_index_python.packages")
    assert share.share_directory() == prefix / "share" / PACKAGE
    data = prefix / "share" / PACKAGE / "data"
    assert find("demo_synthetic.mcap", Resource.RECORDING) == data / "demo_synthetic.mcap"
    assert find("subt_alpha_team", Resource.RECORDING) == data / "subt_alpha_team.mcap"
    scenarios = prefix / "share" / PACKAGE / "config" / "scenarios"
    assert find("demo_synthetic", Resource.SCENARIO) == scenarios / "demo_synthetic.yaml"
    assert find("planner.yaml", Resource.CONFIG) == prefix / "share" / PACKAGE / "config" / "planner.yaml"
    # a file of that name in the working directory wins
    (tmp_path / "demo_synthetic.mcap").write_bytes(b"")
    assert find("demo_synthetic.mcap", Resource.RECORDING) == Path("demo_synthetic.mcap")
