"""Record the identification protocol for one driver and write the trips as log files.

    python scripts/record_protocol.py --driver human:17 --out logs/person17
    python scripts/record_protocol.py --driver mypkg.people:Alice --out logs/alice
    python scripts/record_protocol.py --driver human:17 --traffic --out logs/person17_traffic

Drives the trips of :class:`koopenv.data.protocol.IdentificationProtocol`
(``docs/identification_protocol.md``; its DP trip included) with the given driver in the
seat and writes one CSV per trip in the log schema (``docs/log_schema.md``), plus
``trips.json`` saying which advice each trip showed: the input ``scripts/personalise.py``
expects. ``--traffic`` drives them with lead vehicles on the route (``docs/traffic.md``);
``trips.json`` says so. ``--driver`` takes ``human:<id>``, ``koopman:<id>``, a model file
(``.npz``) or ``package.module:Class`` of a driver object built without arguments (the
batched driver interface, ``docs/driver_interface.md``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from koopenv.atomic import write_atomic  # noqa: E402


@dataclasses.dataclass(frozen=True)
class RecordSettings:
    """What :func:`main` runs."""

    driver: str = "human:17"
    """Who drives: a seat specification or ``package.module:Class``."""
    out: str = "logs/person17"
    """Folder for the CSV files."""
    driver_id: int = 1
    """``driver_id`` written into the logs (>= 1); ``human:<id>`` uses its own id."""
    seed: int = 0
    """Seed of the protocol (its advice and episode seeds)."""
    traffic: bool = False
    """Drive the trips with lead vehicles on the route (``docs/traffic.md``)."""


def parse_args(argv=None) -> RecordSettings:
    from agents.common import add_settings_arguments

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    add_settings_arguments(p, RecordSettings)
    return RecordSettings(**vars(p.parse_args(argv)))


def main(argv=None) -> Path:
    from koopenv.data.protocol import IdentificationProtocol
    from koopenv.data.recording import record_rows
    from koopenv.envs.seat_specs import parse_seat

    st = parse_args(argv)
    try:
        seat = parse_seat(st.driver)
    except ValueError as err:
        raise SystemExit(f"--driver: {err}") from None
    driver = seat.env_value
    person = seat.driver_id if seat.kind == "human" else st.driver_id
    trips = IdentificationProtocol(seed=st.seed, dp_trip=True).trips(person)
    out = Path(st.out)
    out.mkdir(parents=True, exist_ok=True)
    study = record_rows(lambda n, idx: driver, trips, driver_ids=[person] * len(trips),
                        progress=True, **({"traffic": True} if st.traffic else {}))
    logs = []
    for k, key in enumerate(study.trip_keys(person), start=1):
        advisor, seed = trips[k - 1]
        path = out / f"trip{k:02d}.csv"
        write_atomic(path, study[key].to_csv(index=False))
        logs.append({"file": path.name, "advisor": getattr(advisor, "name", "?"),
                     "seed": seed})
        print(f"{path}: {logs[-1]['advisor']}, seed {seed}", flush=True)
    write_atomic(out / "trips.json", json.dumps(
        {"driver": st.driver, "traffic": st.traffic,
         "protocol": IdentificationProtocol(seed=st.seed, dp_trip=True)
         .to_dict(), "trips": logs}, indent=2) + "\n")
    return out


if __name__ == "__main__":
    main()
