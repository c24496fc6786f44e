"""Choose the advisor to ship from a training run: its warm start or its PPO fine-tuning.

    python scripts/select_policy.py --run runs/ppo_driver18 --driver 18 \
        [--incumbent agents/policies/ppo_driver18.zip]

Compares ``<run>/bc_init.zip`` and ``<run>/ppo_final.zip`` by the mean trip cost J on the
run's training seats over validation seeds (:mod:`agents.selection`), copies the better one
to ``<run>/selected.zip`` and writes ``<run>/selection.json``. ``--driver`` is the run's
training seat: a study id (its surrogate), a seat specification or ``population`` (the
population's training drivers, :data:`agents.training.HELD_OUT_DRIVERS` left out,
``--episodes`` seeds each). ``--incumbent`` adds the advisor the run would replace as a
third candidate, kept on a tie. With several seats (``population``) the candidates are
ranked by their worst seat's change of J against the DP advice, each with the signal shield
margin best for it (``--shield-margins``; the chosen one's margin is saved in
``selected.zip``). A candidate held for less
than the identification protocol's shortest hold (an unheld policy) is scored but chosen
only if no candidate is held that long (:mod:`agents.selection`).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def seats(driver: str) -> list[str]:
    """The training seats of ``--driver``."""
    from agents.common import driver_spec
    from agents.training import seat_ids

    ids = seat_ids(driver)
    return [driver_spec(driver)] if ids is None else [f"koopman:{i}" for i in ids]


def main(argv: list[str] | None = None) -> dict:
    """Score the run's candidates, copy the chosen one, print and return the scores."""
    from agents.common.shield import SHIELD_MARGINS_S
    from agents.selection import select_run_policy

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--run", required=True,
                   help="training run folder (scripts/train_advisor.py --out)")
    p.add_argument("--driver", required=True, help="the run's --driver")
    p.add_argument("--episodes", type=int, default=10, help="validation seeds per seat")
    p.add_argument("--incumbent", default=None,
                   help="advisor zip the run would replace (kept unless beaten)")
    p.add_argument("--shield-margins", default=None,
                   help="signal shield margins each candidate is scored with [s], comma list "
                        "('' keeps it unshielded; default "
                        + ",".join(f"{m:g}" for m in SHIELD_MARGINS_S)
                        + " for the population, none for one seat; agents.common.shield)")
    a = p.parse_args(argv)
    try:
        margins = (None if a.shield_margins is None else
                   [float(x) for x in a.shield_margins.split(",") if x.strip()])
    except ValueError:
        raise SystemExit(f"--shield-margins {a.shield_margins!r}: a comma list of numbers "
                         "of seconds") from None
    try:
        out = select_run_policy(a.run, seats(a.driver), episodes=a.episodes,
                                incumbent=a.incumbent, shield_margins=margins)
    except (FileNotFoundError, ValueError) as err:
        raise SystemExit(str(err)) from None
    out["driver"] = a.driver
    (Path(a.run) / "selection.json").write_text(json.dumps(out, indent=2) + "\n")
    def shown(name: str, j: float) -> str:
        held = out["hold_periods"].get(name)
        flag = "" if held is None or name in out["eligible"] else f" (held {held}: not eligible)"
        return f"{name} J {j:.1f}{flag}"

    print(" | ".join(shown(k, v) for k, v in out["mean_J"].items()) + f" -> {out['chosen']}")
    if out["criterion"] == "worst":
        print("chosen by the worst seat's change of J against the DP advice: "
              + " | ".join(f"{k} {v:+.1f}" for k, v in out["worst_change_J"].items()))
    for name, sh in out["shields"].items():
        key = "worst_change_J" if sh["criterion"] == "worst" else "mean_J"
        print(f"{name}: signal shield margin [s], by {key}: "
              + " | ".join(f"{m:g} {v:+.1f}" if key == "worst_change_J" else f"{m:g} {v:.1f}"
                           for m, v in zip(sh["margins_s"], sh[key], strict=True))
              + f" -> {sh['chosen_s']:g}")
    return out


if __name__ == "__main__":
    main()
