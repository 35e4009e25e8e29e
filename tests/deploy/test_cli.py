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
