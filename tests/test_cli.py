"""Tests of morpho.cli and its parser class (morpho._cli_fit.CommandParser): negative numbers with exponents reach
the option's type check in the sub-commands that accept them, and only there."""
import argparse

import pytest

from morpho._cli_fit import CommandParser, accept_negative_numbers
from morpho.cli import build_parser, main as morpho_main


@pytest.mark.parametrize("argv, message", [
    (["fit", "a.xyz", "--ct", "--voxel-size", "-1e-5", "-o", "x.json"],
     "argument --voxel-size: voxel size must be finite and positive, got '-1e-5'"),
    (["describe", "a.tif", "--voxel-size", "-inf"],
     "argument --voxel-size: voxel size must be finite and positive, got '-inf'"),
])
def test_negative_numbers_reach_the_type_check(tmp_path, capsys, argv, message):
    with pytest.raises(SystemExit) as e:
        morpho_main(argv)
    assert e.value.code == 2 and message in capsys.readouterr().err


def test_other_commands_keep_argparse_negative_numbers(capsys):
    # 'library' does not accept negative numbers with exponents: argparse reads -1e-3 as an option
    with pytest.raises(SystemExit):
        morpho_main(["library", "-o", "x.json", "--eps1", "-1e-3", "0.5"])
    assert "--eps1: expected 2 arguments" in capsys.readouterr().err
    parser = build_parser()
    assert isinstance(parser, CommandParser) and parser.negative_values is False


def test_accept_negative_numbers_on_parsers():
    p = accept_negative_numbers(CommandParser())
    p.add_argument("--x", type=float)
    assert p.parse_args(["--x", "-2.5e-3"]).x == -2.5e-3
    plain = argparse.ArgumentParser()
    assert accept_negative_numbers(plain) is plain  # a plain parser keeps argparse's pattern
    plain.add_argument("--x", type=float)
    assert plain.parse_args(["--x", "-2.5"]).x == -2.5
    with pytest.raises(SystemExit):
        plain.parse_args(["--x", "-2.5e-3"])
