"""CLI behaviour: replay of the embedded default, --drop, settings, and one-line errors."""

import numpy as np
import pytest

from navscope.checks import RrdData
from navscope.cli import main
from tests.recordings import write_circle_recording


@pytest.fixture(scope="module")
def circle(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "circle.mcap"
    write_circle_recording(path, duration_s=120.0)
    return path


def test_replay_default_recording(tmp_path, capsys):
    out = tmp_path / "demo.rrd"
    assert main(["replay", "--save", str(out)]) == 0
    data = RrdData(out)
    assert {"/world/truth", "/heading/truth", "/map/truth"} <= set(data.entities)
    assert "replayed" in capsys.readouterr().out


def test_drop_creates_an_outage(circle, tmp_path):
    out = tmp_path / "d.rrd"
    assert main(["replay", str(circle), "--save", str(out), "--drop", "/gps/**@60:"]) == 0
    gps = RrdData(out).series("/world/gps")
    t_s = (gps.t_ns - gps.t_ns[0]) / 1e9
    assert len(t_s) == 60 and t_s.max() < 60
    out2 = tmp_path / "d2.rrd"
    assert main(["replay", str(circle), "--save", str(out2), "--drop", "/gps/fix@30:40",
                 "--drop", "/truth/*"]) == 0
    data = RrdData(out2)
    assert len(data.series("/world/gps").values) == 110
    assert "/world/truth" not in data.entities


def test_world_entities_share_one_origin(circle, tmp_path):
    out = tmp_path / "o.rrd"
    assert main(["replay", str(circle), "--save", str(out)]) == 0
    data = RrdData(out)
    truth, gps = data.series("/world/truth"), data.series("/world/gps")
    np.testing.assert_allclose(truth.values[0], 0.0, atol=1e-6)
    idx = np.searchsorted(truth.t_ns, gps.t_ns)
    # the GPS fixes were written 1e-5 deg (1.11 m) north of the truth
    np.testing.assert_allclose(gps.values[:, 1] - truth.values[idx, 1], 1.11, atol=0.01)


def test_headless_check(circle, tmp_path):
    checks = tmp_path / "c.toml"
    checks.write_text('[[check]]\nname = "course"\nexpr = \'rms("/heading/gps" - '
                      '"/heading/truth") < 1\'\n')
    assert main(["replay", str(circle), "--headless", "--check", str(checks)]) == 0
    checks.write_text('[[check]]\nname = "course"\nexpr = \'rms("/heading/gps") < 1\'\n')
    assert main(["replay", str(circle), "--headless", "--check", str(checks)]) == 1


def test_damaged_recording_replays_with_a_warning(circle, tmp_path, capsys):
    data = circle.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    assert main(["replay", str(cut), "--save", str(tmp_path / "c.rrd")]) == 0
    assert "warning" in capsys.readouterr().err
    assert main(["info", str(cut)]) == 0


@pytest.mark.parametrize("argv,needle", [
    (["replay", "/no/such.mcap", "--headless"], "no such file"),
    (["info", "/no/such.mcap"], "no such file"),
    (["replay", "--headless", "--set", "nosection.key=1"], "unknown settings section"),
    (["replay", "--headless", "--set", "gps.nokey=1"], "unknown setting gps.nokey"),
    (["replay", "--headless", "--set", "gps.enabled=3"], "true or false"),
    (["replay", "--headless", "--set", "broken"], "section.key=value"),
    (["replay", "--headless", "--drop", "gps"], "topic glob"),
    (["replay", "--headless", "--drop", "/gps/**@9:3"], "after its start"),
    (["replay", "--headless", "--check", "/no/checks.toml"], "no such checks file"),
])
def test_errors_are_one_line(argv, needle, capsys):
    assert main(argv) != 0
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_not_an_mcap_and_bad_config(tmp_path, capsys):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"hello")
    assert main(["replay", str(junk), "--headless"]) == 2
    assert main(["info", str(junk)]) == 2
    cfg = tmp_path / "c.toml"
    cfg.write_text("[gps\nx=1")
    assert main(["replay", "--headless", "--config", str(cfg)]) == 2
    err = capsys.readouterr().err
    assert "not an MCAP" in err and "malformed config" in err and "Traceback" not in err


def test_config_file_applies(circle, tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[gps]\nenabled = false\n")
    out = tmp_path / "x.rrd"
    assert main(["replay", str(circle), "--save", str(out), "--config", str(cfg)]) == 0
    assert "/world/gps" not in RrdData(out).entities
