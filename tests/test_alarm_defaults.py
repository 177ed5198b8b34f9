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
