"""CLI spellings: an on-by-default switch is --no-NAME (robust's reference paths), and bench's --only
takes a comma list as well as repeats."""

from __future__ import annotations

import pytest
from swabsim.cli import build_parser, main


def test_an_on_by_default_switch_is_spelled_no_name():
    p = build_parser()
    assert p.parse_args(["robust", "--anatomies", "phantom", "--no-references"]).p_references is False
    assert p.parse_args(["robust", "--anatomies", "phantom"]).p_references is None  # the model's default: on
    with pytest.raises(SystemExit):
        p.parse_args(["robust", "--anatomies", "phantom", "--references"])


def test_bench_only_takes_a_comma_list(capsys):
    rc = main(["bench", "--only", "no_such_row,other_row", "--only", "third_row", "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "['no_such_row', 'other_row', 'third_row']" in err
