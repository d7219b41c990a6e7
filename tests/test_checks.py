"""The headless check language on a real .rrd written by the replay pipeline."""

import numpy as np
import pytest

from navscope.checks import RrdData, load_checks, run_checks, write_junit
from navscope.cli import main
from navscope.errors import UserError
from navscope.sink import RerunSink

T0 = 1_700_000_000_000_000_000


@pytest.fixture(scope="module")
def rrd(tmp_path_factory):
    path = tmp_path_factory.mktemp("rrd") / "run.rrd"
    sink = RerunSink("test")
    sink.save(str(path), None)
    t = T0 + np.arange(100, dtype=np.int64) * 100_000_000  # 10 s at 10 Hz
    truth = np.linspace(170.0, 190.0, 100)
    truth = (truth + 180) % 360 - 180  # crosses the wrap
    sink.scalars("/heading/truth", t, truth)
    sink.scalars("/heading/filter", t[::2], ((truth[::2] + 1.0) + 180) % 360 - 180)
    sink.scalars("/attitude/euler_raw", t, np.column_stack([np.zeros(100), np.ones(100),
                                                            truth]))
    sink.scalars("/err", t, np.r_[np.zeros(50), np.full(50, 10.0)])
    sink.metric("/metrics/heading/filter_rmse_deg", 1.25)
    sink.text("/events", t[:3], ["a", "b", "c"], ["WARN", "INFO", "WARN"])
    sink.close()
    return path


def _run(rrd, *exprs, **extra):
    data = RrdData(rrd)
    checks = [{"name": str(i), "expr": e, **extra} for i, e in enumerate(exprs)]
    return run_checks(data, checks)


def test_series_difference_is_wrapped_and_time_aligned(rrd):
    r = _run(rrd, 'rms("/heading/filter" - "/heading/truth") < 1.01',
             'rms("/heading/filter" - "/heading/truth") > 0.99')
    assert all(x.passed for x in r), r


def test_functions_and_static_metrics(rrd):
    r = _run(rrd, '"/metrics/heading/filter_rmse_deg" <= 1.5',
             'count("/events", level="WARN") == 2', 'count("/events") == 3',
             'exists("/err") and not exists("/nothing")', 'max("/err") == 10',
             'p95("/err") == 10', 'percentile("/err", 40) == 0', 'mean(abs("/err" - 5)) == 5',
             'max("/attitude/euler_raw"[1]) == 1', 'count("/nothing") == 0')
    assert all(x.passed for x in r), [x for x in r if not x.passed]


def test_range_restricts_time(rrd):
    assert _run(rrd, 'max("/err") == 0', range=[0, 4.9])[0].passed
    assert _run(rrd, 'max("/err", range=[0, 4.9]) == 0')[0].passed
    assert not _run(rrd, 'max("/err") == 0')[0].passed


def test_failing_and_unevaluable_checks_fail_with_a_reason(rrd):
    r = _run(rrd, '"/metrics/heading/filter_rmse_deg" < 1', 'rms("/missing") < 1',
             'rms("/err") <', 'foo("/err") < 1', '"/err" < 1')
    assert not any(x.passed for x in r)
    assert "not found" in r[1].detail and "syntax" in r[2].detail
    assert "unknown function" in r[3].detail and "reduce" in r[4].detail


def test_cli_exit_codes_and_junit(rrd, tmp_path, capsys):
    good, bad, broken = tmp_path / "g.toml", tmp_path / "b.toml", tmp_path / "x.toml"
    good.write_text('[[check]]\nname = "ok"\nexpr = \'max("/err") <= 10\'\n')
    bad.write_text('[[check]]\nname = "no"\nexpr = \'max("/err") < 10\'\n')
    broken.write_text("[[check]\nexpr = 1")
    junit = tmp_path / "j.xml"
    assert main(["check", str(rrd), str(good), "--junit", str(junit)]) == 0
    assert 'failures="0"' in junit.read_text()
    assert main(["check", str(rrd), str(bad)]) == 1
    assert "FAIL" in capsys.readouterr().out
    assert main(["check", str(rrd), str(broken)]) == 2
    assert main(["check", str(tmp_path / "none.rrd"), str(good)]) == 2
    notrrd = tmp_path / "n.rrd"
    notrrd.write_bytes(b"garbage")
    assert main(["check", str(notrrd), str(good)]) == 2


def test_load_checks_rejects_bad_tables(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text('[[check]]\nname = "x"\n')
    with pytest.raises(UserError):
        load_checks(p)
    p.write_text('[[check]]\nexpr = "1 < 2"\nrange = [1]\n')
    with pytest.raises(UserError):
        load_checks(p)


def test_junit_escapes(tmp_path):
    from navscope.checks import CheckResult

    out = tmp_path / "j.xml"
    write_junit([CheckResult('a<"b"', "x < 1", False, 'value "2" & more')], out)
    import xml.etree.ElementTree as ET

    root = ET.parse(out).getroot()
    assert root.attrib["failures"] == "1"


from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

_TOKENS = st.sampled_from(['"/err"', '"/heading/truth"', '"/nothing"', "rms(", "max(", "count(",
                           "percentile(", ")", ",", "-", "+", "*", "/", "<", "==", "and", "not",
                           "1", "0.5", "[0]", "range=[0, 2]", "level=\"WARN\"", "abs(", "(",
                           "__import__('os')", "lambda x: x", "x", "'"])


@settings(max_examples=200, deadline=None)
@given(tokens=st.lists(_TOKENS, max_size=12))
def test_any_expression_fails_cleanly_or_evaluates(rrd, tokens):
    results = _run(rrd, " ".join(tokens))
    assert len(results) == 1 and isinstance(results[0].passed, bool)


def test_lines_at_the_same_time_are_all_counted(tmp_path):
    path = tmp_path / "ev.rrd"
    sink = RerunSink("ev")
    sink.save(str(path), None)
    sink.text("/events", [T0, T0, T0, T0 + 5], ["a", "b", "c", "d"], ["WARN", "INFO", "WARN",
                                                                   "WARN"])
    sink.close()
    assert _run(path, 'count("/events", level="WARN") == 3', 'count("/events") == 4')[0].passed
    assert _run(path, 'count("/events") == 4')[0].passed
