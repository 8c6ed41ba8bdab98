"""``twin diagnose``: a condition report of a trajectory (stress, life, defects from the twin's residual)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from twin.errors import TwinError


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``diagnose`` subcommand."""
    p = sub.add_parser("diagnose", help="condition report of a trajectory: stress, life and defect findings",
                       description="Run the twin (the GNN) on a trajectory's ring motion, compare the outer ring's "
                                   "measured net force with the twin's healthy-bearing estimate (envelope analysis at "
                                   "BPFO, BPFI and the cage frequency) and compute the Hertz contact pressure, the "
                                   "static safety factor, the load zone, the ISO 281 rating life and the life used. "
                                   "Writes one JSON report (schema twin/schemas/twin.diagnosis.v1.json).")
    p.add_argument("traj", type=Path, metavar="TRAJ.npz", help="a trajectory from twin simulate")
    p.add_argument("--model", default="default",
                   help="model directory, or a shipped model: 'default' (the most accurate, the default) or 'small' "
                        "(6x faster, the live twin's)")
    p.add_argument("--out", type=Path, default=None, metavar="REPORT.json", help="write the report here")
    p.add_argument("--figures", type=Path, default=None, metavar="DIR",
                   help="write residual, envelope-spectrum and contact-pressure figures (PNG) here")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Diagnose the trajectory, print a summary and write the report (and figures)."""
    import math
    import os

    from twin.monitor.indicators import max_contact_pressure
    from twin.monitor.report import condition_report
    from twin.physics.trajectory import STATE_KEYS, load_state_arrays

    if args.out is not None and args.out.suffix != ".json":
        raise TwinError(f"--out must end in .json, got {args.out}")
    arrays, cfg = load_state_arrays(args.traj, require=("t", *STATE_KEYS, "or_force", "shaft_speed", "cage_angle",
                                                        "inner_angle", "roller_angles"))
    from twin.learn.estimator import BearingEstimator  # torch: only once the input is known to be good

    est = BearingEstimator.load(args.model)
    pred = est.predict(cfg, *(arrays[k] for k in STATE_KEYS), roller_angles=arrays["roller_angles"],
                       threads=os.cpu_count() or 1)  # offline: every core
    report, diagnosis = condition_report(cfg, arrays["t"], arrays["shaft_speed"], arrays["cage_angle"],
                                         arrays["roller_angles"], pred.roller_loads, arrays["or_force"],
                                         pred.or_force, est.model_id)
    text = json.dumps(report, indent=2)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n", encoding="utf-8")
    if args.figures is not None:
        from twin.monitor.figures import plot_report

        plot_report(args.figures, arrays["t"], arrays["or_force"] - pred.or_force,
                    max_contact_pressure(cfg, pred.roller_loads), diagnosis, f"{args.traj.name}, {est.model_id}")
    f = report["characteristic_frequencies"]
    print(f"{args.traj}: {report['samples']} samples ({report['duration_s']:.3g} s) at "
          f"{report['mean_speed_rpm']:.0f} rpm, radial load {report['radial_load']:.0f} N")
    s0, zone = report["static_safety_factor"], report["load_zone"]
    print(f"  max contact pressure {report['max_contact_pressure'] / 1e6:.0f} MPa, static safety factor s0 "
          f"{'-' if s0 is None else f'{s0:.2f}'}, load zone {'-' if zone is None else f'{math.degrees(zone):.0f} deg'}")
    l10 = report["l10"]
    print(f"  L10 {'-' if l10 is None else f'{l10:.4g}'} million revolutions at the mean load "
          f"(C = {report['load_rating'] / 1e3:.1f} kN); life used {report['life_consumed']:.3g}")
    if f is not None:
        print(f"  BPFO {f['bpfo']:.1f} Hz, BPFI {f['bpfi']:.1f} Hz, FTF {f['ftf']:.2f} Hz, BSF {f['bsf']:.1f} Hz")
    for note in report["notes"]:
        print(f"  note: {note}")
    for g in report["findings"]:
        where = f", at {math.degrees(g['angle']):.1f} deg" if g["angle"] is not None else ""
        print(f"  FINDING: {g['kind']} at {g['frequency']:.2f} Hz (expected {g['expected_frequency']:.2f} Hz), "
              f"{g['snr']:.0f} dB{where}")
    if f is not None and not report["findings"]:
        print("  no defect found")
    if args.out is not None:
        print(f"wrote {args.out}")
    return 0
