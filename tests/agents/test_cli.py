"""The console commands run the scripts of the same jobs."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from agents import cli

ROOT = Path(__file__).resolve().parents[2]


def test_every_declared_command_has_its_script_and_no_other():
    declared = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert set(declared) == set(cli.COMMANDS)
    assert all(target == "agents.cli:main" for target in declared.values())
    for script in cli.COMMANDS.values():
        assert (cli.SCRIPTS_DIR / f"{script}.py").is_file(), script


def test_a_command_passes_its_arguments_to_the_script(monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["koopenv-train", "--help"])
    with pytest.raises(SystemExit) as done:
        cli.main()
    assert done.value.code == 0
    assert "--warm-start" in capsys.readouterr().out


def test_unknown_commands_and_a_missing_checkout_are_clear_errors(monkeypatch, tmp_path):
    monkeypatch.setattr(sys, "argv", ["koopenv-nothing"])
    with pytest.raises(SystemExit, match="unknown koopenv command"):
        cli.main()
    monkeypatch.setattr(cli, "SCRIPTS_DIR", tmp_path)
    monkeypatch.setattr(sys, "argv", ["koopenv-train"])
    with pytest.raises(SystemExit, match="pip install -e"):
        cli.main()


def test_the_installed_command_exists():
    exe = Path(sys.executable).parent / "koopenv-evaluate"
    if not exe.exists():
        pytest.skip("console scripts not installed in this environment")
    out = subprocess.run([str(exe), "--help"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and "--policy" in out.stdout
