"""The package installs as a wheel: its data are real files in the wheel, found by importlib.resources.

A full install into a clean venv, run from outside the checkout, is in .ci/run (it needs the
dependencies downloaded); here: the wheel's contents, and the name resolution of shipped set-ups.
"""

from __future__ import annotations

import stat
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

import qpsafe
from qpsafe import data
from qpsafe.errors import ConfigError
from qpsafe.loop import load_commands

ROOT = Path(__file__).resolve().parent.parent


def _shipped_sources() -> dict[str, Path]:
    """Wheel member → the checkout file it must be a copy of."""
    out = {"qpsafe/data/constants.toml": ROOT / "proofs" / "constants.toml"}
    for p in sorted((ROOT / "configs").rglob("*")):
        if p.suffix in (".toml", ".csv") and p.is_file():
            out[f"qpsafe/data/configs/{p.relative_to(ROOT / 'configs').as_posix()}"] = p
    for p in sorted((ROOT / "qpsafe").rglob("*.dbc")):
        out[p.relative_to(ROOT).as_posix()] = p
    return out


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    dist = tmp_path_factory.mktemp("dist")
    subprocess.run([sys.executable, "-m", "pip", "wheel", str(ROOT), "--no-deps", "--no-build-isolation",
                    "-q", "-w", str(dist)], check=True, cwd=dist)
    (whl,) = dist.glob("qpsafe-*.whl")
    return whl


def test_wheel_holds_real_copies_of_the_package_data(wheel):
    sources = _shipped_sources()
    assert "qpsafe/data/configs/seated.toml" in sources and "qpsafe/deploy/qpsafe.dbc" in sources
    with zipfile.ZipFile(wheel) as z:
        infos = {i.filename: i for i in z.infolist()}
        for member, src in sources.items():
            assert member in infos, f"{member} is not in the wheel"
            mode = infos[member].external_attr >> 16
            assert not stat.S_ISLNK(mode), f"{member} is a link in the wheel"
            assert z.read(member) == src.read_bytes(), f"{member} differs from {src}"
        assert "qpsafe/data/__init__.py" in infos and "qpsafe/deploy/__init__.py" in infos


def test_checkout_has_one_source_of_truth():
    """qpsafe/data links to the files the README, the proofs and their binding test read."""
    assert (ROOT / "qpsafe" / "data" / "configs").resolve() == (ROOT / "configs").resolve()
    assert (ROOT / "qpsafe" / "data" / "constants.toml").resolve() == (ROOT / "proofs" / "constants.toml").resolve()
    assert data.CONSTANTS_FILE.read_bytes() == (ROOT / "proofs" / "constants.toml").read_bytes()
    assert set(data.setups()) >= {"seated", "lying"}
    assert set(data.command_scripts()) >= {"series1_boundary", "series2_along", "series3_circumvent"}


def test_shipped_setups_resolve_by_name_outside_the_checkout(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for given in ("seated", "seated.toml", "configs/seated.toml"):
        cfg = qpsafe.load_config(given)
        assert cfg.path.resolve() == (ROOT / "configs" / "seated.toml").resolve(), given
    cmds = load_commands("configs/commands/series2_along.csv")
    assert load_commands("series2_along").t.tolist() == cmds.t.tolist()
    with pytest.raises(ConfigError, match="cannot read"):
        qpsafe.load_config("no_such_setup")
    with pytest.raises(ConfigError, match="cannot read"):
        qpsafe.load_config("elsewhere/seated.toml")   # only bare names and configs/... fall back
    with pytest.raises(ConfigError, match="cannot read"):
        load_commands("no_such_script")


def test_a_file_in_the_working_directory_wins(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "configs").mkdir()
    text = (ROOT / "configs" / "seated.toml").read_text().replace("rate = 50.0", "rate = 80.0")
    (tmp_path / "configs" / "seated.toml").write_text(text)
    cfg = qpsafe.load_config("configs/seated.toml")
    assert cfg.path == Path("configs/seated.toml") and cfg.controller.rate == 80.0
    (tmp_path / "seated").write_text("not toml [")
    with pytest.raises(ConfigError, match="not valid TOML"):
        qpsafe.load_config("seated")
