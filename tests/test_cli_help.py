"""Every option of every verb says its default in ``--help`` (issue 13, item 7)."""

from __future__ import annotations

import argparse

import pytest

from pwmp.cli import build_parser


def _verbs():
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices


@pytest.mark.parametrize("verb", sorted(_verbs()))
def test_every_option_with_a_value_shows_its_default(verb):
    p = _verbs()[verb]
    fmt = p._get_formatter()
    missing = []
    for action in p._actions:
        if not action.option_strings or action.nargs == 0:
            continue                       # positionals, flags (off unless given)
        shown = fmt._expand_help(action) if action.help else ""
        if "default" not in shown:
            missing.append("/".join(action.option_strings))
    assert not missing, f"pwmp {verb} --help: no default shown for {missing}"


def test_a_shown_default_is_the_option_default():
    p = _verbs()["replay"]
    text = p.format_help()
    assert "--batch BATCH" in text and "(default 1)" in text      # said by its help
    action = next(a for a in p._actions if "--topic" in a.option_strings)
    assert "(default /joint_states)" in p._get_formatter()._expand_help(action)
