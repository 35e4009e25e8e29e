import subprocess
import sys

import pytest

from deploy.cli import COMMANDS, main


def test_top_level_help_lists_every_command(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    for name in COMMANDS:
        assert f"  {name} " in out


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_every_command_has_help_with_an_example(name):
    r = subprocess.run([sys.executable, "-m", "deploy.cli", name, "--help"], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stderr
    assert "example" in r.stdout.lower() and f"glh {name}" in r.stdout


def test_unknown_command_is_an_error(capsys):
    assert main(["frobnicate"]) == 2
    assert "unknown command 'frobnicate'" in capsys.readouterr().err


def test_bad_glove_options_exit_with_a_message():
    r = subprocess.run([sys.executable, "-m", "deploy.cli", "glove", "--rig", "Bad/Rig", "--duration", "1"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "invalid rig name 'Bad/Rig'" in r.stderr


def _subcommands(parser) -> list[str]:
    import argparse
    return [name for a in parser._actions if isinstance(a, argparse._SubParsersAction) for name in a.choices]


def _sim_and_bench() -> list[str]:
    from deploy.bench import BENCHES as BENCH
    from edge.sim.cli import build_parser
    return [f"sim {s}" for s in _subcommands(build_parser())] + [f"bench {b}" for b in BENCH]


def test_top_level_one_liners_name_every_sim_and_bench_subcommand():
    for cmd in _sim_and_bench():
        top, sub = cmd.split()
        assert sub in COMMANDS[top][1], f"`glh --help` line of {top!r} omits {sub!r}"


@pytest.mark.parametrize("cmd", _sim_and_bench())
def test_sim_and_bench_subcommands_describe_themselves_with_an_example(cmd):
    r = subprocess.run([sys.executable, "-m", "deploy.cli", *cmd.split(), "--help"], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stderr
    description = r.stdout.split("\n\n")[1]  # argparse: usage, blank line, description
    assert not description.startswith(("options:", "positional arguments:")), f"glh {cmd} --help has no description"
    assert description.count("`") % 2 == 0, f"stray backtick: {description!r}"
    assert "example" in r.stdout.lower() and f"glh {cmd}" in r.stdout.split("example", 1)[1]


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_top_level_command_help_has_no_stray_backtick(name):
    r = subprocess.run([sys.executable, "-m", "deploy.cli", name, "--help"], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stderr
    description = r.stdout.split("\n\n")[1]
    assert description.count("`") % 2 == 0, f"glh {name} --help: stray backtick in {description!r}"
