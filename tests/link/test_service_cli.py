"""``quad-offboard fly`` / ``demo`` input errors and the no-autopilot path (real sockets, no SITL)."""

from __future__ import annotations

import json

import pytest

from quad_offboard.cli import main
from quad_offboard.service.config import FlyConfig, load_fly_config


def test_bad_url_is_a_configuration_error(capsys):
    assert main(["fly", "--connect", "udpin://:14540", "--scenario", "circle", "--headless"]) == 2
    assert "give a host, e.g. udpin://127.0.0.1:14540" in capsys.readouterr().err


def test_unknown_scenario_gets_a_did_you_mean(capsys):
    assert main(["fly", "--connect", "udpin://127.0.0.1:0", "--scenario", "circel", "--headless"]) == 2
    assert "did you mean 'circle'" in capsys.readouterr().err


def test_bad_fly_config_key_names_file_and_key(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("safety:\n  telemetry_timout_s: 0.2\n")
    assert main(["fly", "--connect", "udpin://127.0.0.1:0", "--scenario", "circle", "--config", str(bad),
                 "--headless"]) == 2
    err = capsys.readouterr().err
    assert "bad.yaml" in err and "did you mean 'telemetry_timeout_s'" in err


def test_bad_values_are_rejected_with_the_reason(tmp_path, capsys):
    assert main(["fly", "--connect", "udpin://127.0.0.1:0", "--scenario", "circle", "--rate", "0.5",
                 "--headless"]) == 2
    assert "rate_hz" in capsys.readouterr().err
    short = tmp_path / "short.yaml"
    short.write_text("prearm_stream_s: 0.2\n")
    assert main(["fly", "--connect", "udpin://127.0.0.1:0", "--scenario", "circle", "--config", str(short),
                 "--headless"]) == 2
    assert "at least 1 s" in capsys.readouterr().err


def test_default_config_file_matches_the_dataclass_defaults():
    assert load_fly_config("default") == FlyConfig()


def test_no_autopilot_exits_4_with_an_actionable_message(tmp_path, capsys):
    cfg = tmp_path / "quick.yaml"
    cfg.write_text("connect_timeout_s: 0.5\n")
    out = tmp_path / "fly.json"
    code = main(["fly", "--connect", "udpin://127.0.0.1:0", "--scenario", "circle", "--config", str(cfg),
                 "--controller", "fixed", "--headless", "--json", str(out), "--log", str(tmp_path / "log")])
    assert code == 4
    err = capsys.readouterr().err
    assert "no autopilot heartbeat" in err and "is the URL/port right?" in err
    doc = json.loads(out.read_text())
    assert doc["exit_code"] == 4 and doc["completed"] is False and doc["ticks"] == 0
    assert (tmp_path / "log" / "fly.log").read_text().count("no autopilot heartbeat") >= 1


@pytest.mark.parametrize("cmd", ["fly", "demo"])
def test_help_lists_the_flags(cmd, capsys):
    with pytest.raises(SystemExit):
        main([cmd, "--help"])
    text = capsys.readouterr().out
    for flag in ("--scenario", "--output", "--lockstep", "--headless", "--log", "--json", "--rate"):
        assert flag in text


def test_nobody_listening_on_tcp_exits_4(tmp_path, capsys):
    import socket

    with socket.socket() as s:  # a free TCP port with nobody listening on it
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cfg = tmp_path / "quick.yaml"
    cfg.write_text("connect_timeout_s: 0.5\n")
    assert main(["fly", "--connect", f"tcp://127.0.0.1:{port}", "--scenario", "circle", "--config", str(cfg),
                 "--headless"]) == 4
    assert f"cannot open tcp://127.0.0.1:{port}" in capsys.readouterr().err
