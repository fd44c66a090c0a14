"""Bundled configurations by name, user files by path, and what the packaging must keep listing.

Every bundled name of every kind resolves through :func:`quad_offboard.config.resolve_config` and loads
with its own loader; a path (or a name that is an existing file) wins over a bundled name; an unknown name
is an error that lists the known ones. The command-line help is plain text (no reStructuredText markup),
and pyproject.toml lists every package directory (the package-dir mapping of ``config/`` needs an explicit
list, which would silently drop a new subpackage from the wheel).
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import yaml

from quad_offboard.campaign.spec import load_campaign
from quad_offboard.config import ConfigError, bundled_root, config_kinds, config_names, load_yaml, resolve_config
from quad_offboard.control.factory import load_preset
from quad_offboard.scenario import load_scenario
from quad_offboard.service.config import load_fly_config
from quad_offboard.vehicle.params import load_vehicle
from sitl.config import load_sitl_config

ROOT = Path(__file__).resolve().parent.parent

LOADERS = {
    "vehicles": load_vehicle,
    "controllers": load_preset,
    "scenarios": load_scenario,
    "sitl": load_sitl_config,
    "fly": load_fly_config,
    "campaigns": load_campaign,
}


def test_config_kinds_are_the_subdirectories_of_config():
    # any subdirectory of config/ is a kind: one added later needs no change to the resolver
    assert set(LOADERS) <= set(config_kinds())
    if (ROOT / "pyproject.toml").is_file():
        on_disk = sorted(p.name for p in (ROOT / "config").iterdir() if p.is_dir() and not p.name.startswith("_"))
        assert config_kinds() == on_disk


@pytest.mark.parametrize("kind", sorted(LOADERS))
def test_every_bundled_name_resolves_and_loads(kind):
    names = config_names(kind)
    assert names, f"no bundled {kind}"
    for name in names:
        path = resolve_config(name, kind)
        assert path.is_file() and path.name == f"{name}.yaml"
        assert path.parent == bundled_root() / kind
        LOADERS[kind](name)


def test_the_defaults_the_commands_use_are_bundled():
    assert {"paper"} <= set(config_names("vehicles"))
    assert {"paper", "recommended", "fixed", "pid"} <= set(config_names("controllers"))
    assert {"circle", "elevation", "hover"} <= set(config_names("scenarios"))
    assert {"default", "px4", "ardupilot"} <= set(config_names("sitl"))
    assert {"default"} <= set(config_names("fly"))


def _heavier_paper(dest: Path) -> float:
    data = load_yaml(resolve_config("paper", "vehicles"))
    data["mass_kg"] = float(data["mass_kg"]) * 1.5
    dest.write_text(yaml.safe_dump(data))
    return data["mass_kg"]


def test_a_user_path_is_read_from_where_it_is(tmp_path):
    mass = _heavier_paper(tmp_path / "heavy.yaml")
    assert load_vehicle(tmp_path / "heavy.yaml").mass_kg == pytest.approx(mass)
    assert load_vehicle(str(tmp_path / "heavy.yaml")).mass_kg == pytest.approx(mass)
    assert load_vehicle("paper").mass_kg == pytest.approx(mass / 1.5)


def test_a_relative_path_and_a_name_that_is_a_file_win_over_the_bundled_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "mine").mkdir()
    mass = _heavier_paper(tmp_path / "mine" / "paper.yaml")
    assert load_vehicle("mine/paper.yaml").mass_kg == pytest.approx(mass)
    _heavier_paper(tmp_path / "paper")  # a file named like a bundled vehicle, in the working directory
    assert resolve_config("paper", "vehicles") == Path("paper")
    assert load_vehicle("paper").mass_kg == pytest.approx(mass)


def test_a_directory_named_like_a_bundled_config_does_not_hide_it(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "circle").mkdir()
    assert load_scenario("circle").name == "circle"


def test_an_unknown_name_lists_the_known_ones():
    with pytest.raises(ConfigError) as err:
        load_scenario("circel")
    msg = str(err.value)
    assert msg.startswith("no scenario named 'circel'; known: ")
    for name in config_names("scenarios"):
        assert name in msg
    assert "did you mean 'circle'?" in msg
    with pytest.raises(ConfigError, match=r"no vehicle named 'zzz'; known: paper.*path of a YAML file"):
        load_vehicle("zzz")


def test_a_missing_file_is_named():
    with pytest.raises(ConfigError, match=r"nowhere/x\.yaml: no such file"):
        load_vehicle("nowhere/x.yaml")
    with pytest.raises(ConfigError, match=r"nowhere/x: no such file"):
        load_sitl_config("nowhere/x")


def test_an_unknown_kind_lists_the_kinds():
    with pytest.raises(ConfigError, match=r"no bundled configuration kind 'vehicle'; known: .*vehicles"):
        resolve_config("paper", "vehicle")


# reStructuredText that argparse would print as it is: ``literal``, :role:`target`, `interpreted`
MARKUP = re.compile(r"``|:[a-z]+:`|`[^`\s][^`]*`")


def _help(main, argv, capsys) -> str:
    with pytest.raises(SystemExit) as done:
        main(argv)
    assert done.value.code == 0
    return capsys.readouterr().out


def test_help_is_plain_text(capsys):
    from quad_offboard.cli import COMMANDS
    from quad_offboard.cli import main as offboard_main
    from sitl.cli import main as sitl_main

    texts = {"quad-offboard": _help(offboard_main, ["--help"], capsys),
             "quad-sitl": _help(sitl_main, ["--help"], capsys)}
    for cmd in COMMANDS:
        texts[f"quad-offboard {cmd}"] = _help(offboard_main, [cmd, "--help"], capsys)
    for prog, text in texts.items():
        assert text.startswith(f"usage: {prog}"), prog
        found = MARKUP.findall(text)
        assert not found, f"{prog} --help shows markup: {found}"


def test_pyproject_lists_every_package_and_maps_config():
    tomllib = pytest.importorskip("tomllib")
    if not (ROOT / "pyproject.toml").is_file():
        pytest.skip("not a source checkout")
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    on_disk = {".".join(p.parent.relative_to(ROOT).parts)
               for top in ("quad_offboard", "sitl") for p in (ROOT / top).rglob("__init__.py")}
    listed = set(cfg["packages"])
    missing = sorted(on_disk - listed)
    assert not missing, f"add {missing} to [tool.setuptools] packages in pyproject.toml (or the wheel lacks them)"
    assert cfg["package-dir"] == {"quad_offboard.bundled": "config"}
    assert "quad_offboard.bundled" in listed
    assert cfg["package-data"]["quad_offboard.bundled"] == ["**/*.yaml"]
