"""Console commands for the main jobs: ``koopenv-train``, ``koopenv-evaluate``, ...

Each runs the script of the same job in the checkout's ``scripts/`` folder with the command
line it was given, so ``koopenv-train --driver 18 --out runs/ppo_driver18`` is
``python scripts/train_advisor.py --driver 18 --out runs/ppo_driver18``. The scripts are the
documented, reproducible form (each records its own command in its outputs); these commands
save typing the path. They need the source checkout the project is installed from
(``pip install -e .``, as ``make setup`` does): a wheel carries no ``scripts/``, and the
command then says so.
"""

from __future__ import annotations

import runpy
import sys
from pathlib import Path

COMMANDS = {
    "koopenv-demo": "demo",
    "koopenv-study": "generate_study",
    "koopenv-train": "train_advisor",
    "koopenv-evaluate": "evaluate",
    "koopenv-record": "record_protocol",
    "koopenv-personalise": "personalise",
    "koopenv-fidelity": "closed_loop_fidelity",
    "koopenv-transfer": "transfer",
    "koopenv-stress": "stress",
}
"""Console command -> script in ``scripts/`` (``pyproject.toml`` declares the same)."""

SCRIPTS_DIR = Path(__file__).resolve().parents[1] / "scripts"
"""Where the scripts are: beside the ``agents`` package in the checkout."""


def run_script(name: str) -> None:
    """Run ``scripts/<name>.py`` as ``__main__`` with the current ``sys.argv[1:]``.

    :param name: the script's file name without ``.py``
    :raises SystemExit: if the checkout's ``scripts/`` folder is not there
    """
    path = SCRIPTS_DIR / f"{name}.py"
    if not path.is_file():
        raise SystemExit(f"{Path(sys.argv[0]).name}: {path} not found; the console commands "
                         "run the scripts of the source checkout: install it with "
                         "'pip install -e .' from the checkout (or run the script there)")
    sys.argv[0] = str(path)
    runpy.run_path(str(path), run_name="__main__")


def main() -> None:
    """Entry point of every command: the script is looked up by the command's name."""
    command = Path(sys.argv[0]).name
    if command not in COMMANDS:
        raise SystemExit(f"unknown koopenv command {command!r}; commands: "
                         f"{', '.join(COMMANDS)}")
    run_script(COMMANDS[command])
