"""The `alice` command's dispatch and user-error handling."""

from __future__ import annotations

import subprocess
import sys

from alice.cli import COMMANDS, main


def test_help_lists_every_command(capsys) -> None:  # type: ignore[no-untyped-def]
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    for name in COMMANDS:
        assert name in out


def test_unknown_command_exits_2_and_names_the_choices(capsys) -> None:  # type: ignore[no-untyped-def]
    assert main(["fly"]) == 2
    err = capsys.readouterr().err
    assert "'fly'" in err and "experiment" in err


def test_every_registered_command_module_has_a_parser() -> None:
    # Runs each command's --help in a real interpreter: a module that fails to import or
    # lacks build_parser/run fails here, not in the field.
    for name in COMMANDS:
        proc = subprocess.run(
            [sys.executable, "-m", "alice", name, "--help"],
            check=False,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert proc.returncode == 0, (name, proc.stderr)
        assert "usage:" in proc.stdout
