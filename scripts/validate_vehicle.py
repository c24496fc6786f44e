"""Validate the Pacifica Hybrid model against the EPA raw dynamometer results.

For each shipped EPA cycle (UDDS, HWFET, US06) the script runs a charge-sustaining simulation
(ECMS, ending at its starting SoC) and compares the fuel economy with the EPA raw
(unadjusted) charge-sustaining result of the EPA Test Car List; it also runs a
charge-depleting simulation from a full battery and reports the battery energy per mile.

Writes ``results/vehicle_validation.md`` and ``results/vehicle_validation.csv`` and prints the
table. Usage::

    python scripts/validate_vehicle.py [--out results]
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

from koopenv.progress import progress_bar
from koopenv.units import METRES_PER_MILE
from koopenv.vehicle import PACIFICA_HYBRID, load_epa_cycle, simulate_cycle

EPA_RAW_CS_MPG = {"udds": 43.3, "hwfet": 42.9, "us06": 30.7}
"""EPA raw charge-sustaining fuel economy [mi/gal] (EPA Test Car List, MY2022, N9RUE0658;
the FTP figure is reported against the UDDS trace)."""
CYCLE_LABEL = {"udds": "UDDS (FTP)", "hwfet": "HWFET", "us06": "US06"}
TOLERANCE_PCT = 15.0
"""Acceptance band on the charge-sustaining fuel economy [%]."""
CD_BAND_WH_PER_MI = (250.0, 450.0)
"""Physically plausible band of charge-depleting UDDS battery energy [Wh/mi]."""


def validate() -> list[dict[str, object]]:
    """Run the CS and CD simulations per cycle and return one table row per cycle."""
    rows: list[dict[str, object]] = []
    for name in progress_bar(EPA_RAW_CS_MPG, desc="EPA cycles", leave=False):
        t, v, g = load_epa_cycle(name)
        cs = simulate_cycle(t, v, g, strategy="cs")
        cd = simulate_cycle(t, v, g, strategy="cd")
        err = 100.0 * (cs.mpg / EPA_RAW_CS_MPG[name] - 1.0)
        rows.append({
            "cycle": CYCLE_LABEL[name],
            "distance_mi": round(cs.distance_m / METRES_PER_MILE, 3),
            "distance_km": round(cs.distance_m / 1000.0, 3),
            "epa_cs_mpg": EPA_RAW_CS_MPG[name],
            "model_cs_mpg": round(cs.mpg, 2),
            "error_pct": round(err, 2),
            "within_15pct": abs(err) <= TOLERANCE_PCT,
            "cs_soc0": round(cs.soc0, 4),
            "cs_final_soc": round(cs.final_soc, 4),
            "cs_equivalence_factor": round(cs.equivalence_factor, 3),
            "cs_engine_on_pct": round(100.0 * float(cs.ice_on.mean()), 1),
            "cd_battery_wh_per_mi": round(cd.battery_wh_per_mi, 1),
            "cd_mpge_battery": round(cd.mpge, 1),
            "cd_mpge_wall": round(cd.mpge_wall, 1),
            "cd_fuel_g": round(cd.fuel_g, 2),
        })
    return rows


def markdown_table(rows: list[dict[str, object]]) -> str:
    """Format the validation rows and their context as Markdown."""
    head = ("| cycle | distance [mi] | EPA raw CS [mpg] | model CS [mpg] | error [%] | "
            "CS SoC start -> end | ECMS s | engine on [%] | CD battery [Wh/mi] | "
            "CD MPGe (battery / wall) |")
    lines = [head, "|" + " --- |" * 10]
    for r in rows:
        lines.append(
            f"| {r['cycle']} | {r['distance_mi']:.2f} | {r['epa_cs_mpg']:.1f} | "
            f"{r['model_cs_mpg']:.1f} | {r['error_pct']:+.1f} | "
            f"{r['cs_soc0']:.3f} -> {r['cs_final_soc']:.3f} | {r['cs_equivalence_factor']:.2f} | "
            f"{r['cs_engine_on_pct']:.0f} | {r['cd_battery_wh_per_mi']:.0f} | "
            f"{r['cd_mpge_battery']:.0f} / {r['cd_mpge_wall']:.0f} |"
        )
    udds = next(r for r in rows if r["cycle"].startswith("UDDS"))
    lo, hi = CD_BAND_WH_PER_MI
    in_band = lo <= float(udds["cd_battery_wh_per_mi"]) <= hi
    p = PACIFICA_HYBRID
    return "\n".join([
        "# Vehicle model validation: 2017 Chrysler Pacifica Hybrid",
        "",
        "Charge-sustaining (CS) fuel economy against the EPA raw (unadjusted) dynamometer",
        "results of the EPA Test Car List, and charge-depleting (CD) battery energy.",
        "Produced by `python scripts/validate_vehicle.py`.",
        "",
        *lines,
        "",
        f"- CS acceptance band: +/-{TOLERANCE_PCT:.0f} % of EPA; all cycles within: "
        f"{all(bool(r['within_15pct']) for r in rows)}.",
        "- CS: ECMS (`simulate_cycle(..., strategy=\"cs\")`), equivalence factor searched so the",
        "  cycle ends at its starting SoC; fuel economy is not corrected for the residual SoC.",
        f"- CD UDDS battery energy at the battery terminals: {udds['cd_battery_wh_per_mi']:.0f} "
        f"Wh/mi, plausible band {lo:.0f}-{hi:.0f} Wh/mi: {in_band}. For comparison the EPA "
        "label (84 MPGe combined, adjusted, at the wall) is about 401 Wh/mi.",
        f"- MPGe uses 33.7 kWh/gal; 'wall' divides battery energy by the charger efficiency "
        f"{p.charger_efficiency:.2f}.",
        f"- Calibrated figures: Willans efficiency {p.engine_willans_efficiency}, motor/inverter "
        f"efficiency {p.motor_efficiency}, auxiliary load {p.aux_power_w:.0f} W "
        "(sources and ranges in `koopenv/vehicle/params.py`).",
        "",
    ])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("results"), help="output folder")
    args = parser.parse_args()
    rows = validate()
    args.out.mkdir(parents=True, exist_ok=True)
    text = markdown_table(rows)
    (args.out / "vehicle_validation.md").write_text(text)
    with open(args.out / "vehicle_validation.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    print(text)


if __name__ == "__main__":
    main()
