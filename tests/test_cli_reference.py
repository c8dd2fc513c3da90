"""docs/options.md is the CLI's own option table (generated, current), and one option name
means one kind of value across every command (a flag, a file, a directory or a value)."""

from __future__ import annotations

import collections
import re
from pathlib import Path

import pytest
import typer

from trackagent.cli.main import app
from trackagent.cli.reference import _commands, _is_argument, _value, option_table

DOC = Path(__file__).resolve().parents[1] / "docs" / "options.md"


def test_docs_option_table_is_current():
    assert DOC.read_text(encoding="utf-8") == option_table(app), (
        "docs/options.md is out of date: python -m trackagent.cli.reference > docs/options.md")


def test_table_has_every_command_and_option():
    text = option_table(app)
    for full, cmd in _commands(typer.main.get_command(app)):
        assert f"## `trackagent {full}`" in text
        for p in cmd.params:
            if not _is_argument(p) and p.name != "help":
                assert f"`{p.opts[0]}`" in text, (full, p.opts)


def kind(value: str) -> str:
    if value == "flag":
        return "flag"
    if "DIR" in value.split("|")[0]:
        return "dir"
    return "file" if "FILE" in value or re.search(r"\.[a-z]+$", value) else "value"


def meanings() -> dict[str, set[tuple[str, str]]]:
    """Option name -> {(kind, command)}."""
    out = collections.defaultdict(set)
    for full, cmd in _commands(typer.main.get_command(app)):
        for p in cmd.params:
            if _is_argument(p) or p.name == "help":
                continue
            for name in (*p.opts, *p.secondary_opts):
                out[name].add((kind(_value(p)), full))
    return out


def test_one_option_name_one_kind_of_value():
    mixed = {name: sorted(uses) for name, uses in meanings().items() if len({k for k, _ in uses}) > 1}
    assert not mixed, f"one name, several kinds of value: {mixed}"


@pytest.mark.parametrize("name, expected", [("--out", "dir"), ("--plot", "file"), ("--overwrite", "flag"),
                                            ("--save", "file"), ("--trackers", "value")])
def test_the_shared_words(name, expected):
    assert {k for k, _ in meanings()[name]} == {expected}


def test_kind_classifier():
    assert [kind(v) for v in ("flag", "DIR", "FILE.png", "[TRACKER=]FILE", "NAMES", "DIR|ARCHIVE", "CONFIG.json")] == \
        ["flag", "dir", "file", "file", "value", "dir", "file"]
