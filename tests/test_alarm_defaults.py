"""The alarm timing defaults: one constant, quoted by the CLI help and docs/alarm_timing.md.

``pwmp.cli._args.ALARM_DEFAULTS`` holds the values chosen by
``benchmarks/alarm_timing_benchmark.py``; ``pwmp detect`` and ``pwmp plot`` default to
them, their ``--help`` shows them, and the docs' table of chosen values must say the
same (a change on either side fails here, naming the row).
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from pwmp.cli import build_parser
from pwmp.cli._args import ALARM_DEFAULTS

DOC = (Path(__file__).resolve().parents[1] / "docs" / "alarm_timing.md").read_text()

#: (field of AlarmParams, option, unit in the docs' table)
FIELDS = [("on_delay", "--on-delay", " s"), ("off_delay", "--off-delay", " s"),
          ("clear_ratio", "--clear-ratio", "")]
VERBS = {"detect": ["detect", "M", "D"], "plot": ["plot", "M", "D", "-o", "x.png"]}


@pytest.mark.parametrize("verb", list(VERBS))
def test_cli_defaults_are_the_constant(verb):
    args = build_parser().parse_args(VERBS[verb])
    for field, _opt, _unit in FIELDS:
        assert getattr(args, field) == getattr(ALARM_DEFAULTS, field), (verb, field)


@pytest.mark.parametrize("verb", list(VERBS))
def test_help_quotes_the_constant(verb, capsys):
    with pytest.raises(SystemExit):
        build_parser().parse_args([verb, "--help"])
    text = " ".join(capsys.readouterr().out.split())
    for field, opt, _unit in FIELDS:
        value = f"{getattr(ALARM_DEFAULTS, field):g}"
        found = re.search(re.escape(opt) + r" \S+ [^-]*?default (\S+?)\)", text)
        assert found, f"{verb} --help does not quote a default for {opt}"
        assert found.group(1) == value, f"{verb} {opt}: help says {found.group(1)}"


@pytest.mark.parametrize("field,opt,unit", FIELDS, ids=[f for f, _, _ in FIELDS])
def test_docs_quote_the_constant(field, opt, unit):
    row = re.search(rf"^\| `{field}` \(`{re.escape(opt)}`\) \| \*\*([\d.]+){unit}\*\* \|",
                    DOC, re.MULTILINE)
    assert row, f"docs/alarm_timing.md has no chosen-values row for {field}"
    assert float(row.group(1)) == getattr(ALARM_DEFAULTS, field), (
        f"docs/alarm_timing.md says {field} = {row.group(1)}, the code "
        f"{getattr(ALARM_DEFAULTS, field)}")


def test_the_cli_defaults_are_the_detectors():
    """``pwmp detect`` and the agent (``AlarmParams()``) alarm on the same timing."""
    from pwmp.cli._args import ALARM_DEFAULTS
    from pwmp.models.core.alarms import AlarmParams

    assert ALARM_DEFAULTS == AlarmParams()


def test_agent_detector_section_sets_the_alarm_timing(tmp_path):
    from pwmp.agent.config import ConfigError, DetectorSettings, load_config
    from pwmp.models.core.alarms import AlarmParams

    model = tmp_path / "m.pwmp"
    model.write_bytes(b"")
    base = f'[[robots]]\nname = "r1"\nmodel = "{model.name}"\n'
    path = tmp_path / "a.toml"
    path.write_text(base)
    assert load_config(path).detector.alarms == AlarmParams()        # the one default
    path.write_text("[detector]\noff_delay = 1.5\nclear_ratio = 0.9\ndomain_delay = 2\n"
                    "latching = true\n" + base)
    a = load_config(path).detector.alarms
    assert (a.off_delay, a.clear_ratio, a.domain_delay, a.latching) == (1.5, 0.9, 2.0, True)
    for bad in ("off_delay = -1", "clear_ratio = 1.5", 'on_delay = "x"'):
        path.write_text(f"[detector]\n{bad}\n" + base)
        with pytest.raises(ConfigError, match=r"\[detector"):
            load_config(path)
    assert DetectorSettings(alarms=AlarmParams(latching=True)).latching


def test_detect_and_plot_take_the_domain_delay(capsys):
    from pwmp.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["detect", "--help"])
    assert exc.value.code == 0
    assert f"default {ALARM_DEFAULTS.domain_delay:g})" in capsys.readouterr().out


def test_agent_docs_quote_the_agent_alarm_defaults():
    text = (Path(__file__).resolve().parents[1] / "docs" / "agent.md").read_text()
    row = re.search(r"`detector.on_delay`, `off_delay`, `clear_ratio`, `domain_delay` \| "
                    r"`AlarmParams\(\)`: ([\d.]+) s, ([\d.]+) s, ([\d.]+), ([\d.]+) s \|", text)
    assert row, "docs/agent.md no longer quotes the agent's alarm timing"
    d = ALARM_DEFAULTS
    assert tuple(map(float, row.groups())) == (d.on_delay, d.off_delay, d.clear_ratio,
                                               d.domain_delay)
