"""``econav energy PATH.csv``: ECEM energy of a path (paper Eqs 6-10)."""

from __future__ import annotations

import argparse
import json
import math

HELP = "ECEM energy (paper Eqs 6-10) of a path CSV with columns x, y, z [m]"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("path", help="CSV file with a header row and columns x, y, z in metres")
    p.add_argument("--json", action="store_true", help="print machine-readable JSON")
    p.add_argument("--eta-us", type=float, default=25.0, help="uphill rate eta_us [u/m] (default 25)")
    p.add_argument("--eta-ds", type=float, default=0.25, help="downhill rate eta_ds [u/m] (default 0.25)")
    p.add_argument(
        "--base-per-m",
        type=float,
        default=0.0,
        help="rolling-resistance variant: extra cost per metre [u/m] (default 0 = the paper's model)",
    )
    p.add_argument(
        "--steep-descent",
        choices=("clamp", "error"),
        default="clamp",
        help="descents steeper than 45 deg: cost 0 (clamp, default) or refuse the path (error)",
    )


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from econav.controller.energy import EcemParams, segment_energies
    from econav.controller.pathfile import read_path_csv
    from econav.errors import CommandError, PathFileError

    for flag in ("eta_us", "eta_ds", "base_per_m"):
        v = getattr(args, flag)
        if not math.isfinite(v) or v < 0:
            raise CommandError(f"--{flag.replace('_', '-')} must be a finite number >= 0, got {v}")
    params = EcemParams(args.eta_us, args.eta_ds, args.base_per_m, args.steep_descent)
    points = read_path_csv(args.path)
    with np.errstate(over="ignore", invalid="ignore"):  # an overflow is refused below, not warned about
        seg = segment_energies(points, params)
        totals = np.array([seg.total_energy, seg.total_length])
    finite = np.isfinite(seg.length) & np.isfinite(seg.energy)
    if not finite.all():
        i = int(np.flatnonzero(~finite)[0])
        raise PathFileError(
            f"{args.path}: segment {i} (points {i + 1} to {i + 2}): its length or energy overflows "
            "a float (coordinates or rates too large)"
        )
    if not np.isfinite(totals).all():
        raise PathFileError(f"{args.path}: the path's total length or energy overflows a float")
    slope_deg = np.degrees(seg.slope)
    report = {
        "path": args.path,
        "points": len(points),
        "segments": len(seg.energy),
        "total_energy_u": seg.total_energy,
        "path_length_m": seg.total_length,
        "energy_per_m_u": seg.total_energy / seg.total_length if seg.total_length > 0 else 0.0,
        "segment_energy_u": {
            "min": float(seg.energy.min()),
            "mean": float(seg.energy.mean()),
            "max": float(seg.energy.max()),
        },
        "segment_slope_deg": {"min": float(slope_deg.min()), "max": float(slope_deg.max())},
        "uphill_segments": int((seg.slope > 0).sum()),
        "level_segments": int((seg.slope == 0).sum()),
        "downhill_segments": int((seg.slope < 0).sum()),
        "clamped_steep_descents": int((slope_deg < -45.0).sum()),
        "model": {
            "eta_us": params.eta_us,
            "eta_ds": params.eta_ds,
            "base_per_m": params.base_per_m,
            "steep_descent": params.steep_descent,
        },
    }
    if args.json:
        print(json.dumps(report, indent=2, allow_nan=False))
        return 0
    e, s = report["segment_energy_u"], report["segment_slope_deg"]
    print(f"path           {args.path} ({report['points']} points, {report['segments']} segments)")
    print(f"total energy   {report['total_energy_u']:.3f} u")
    print(f"path length    {report['path_length_m']:.3f} m  ({report['energy_per_m_u']:.3f} u/m)")
    print(f"segment energy min {e['min']:.4f}  mean {e['mean']:.4f}  max {e['max']:.4f} u")
    print(f"segment slope  min {s['min']:.2f}  max {s['max']:.2f} deg")
    print(
        f"segments       {report['uphill_segments']} uphill, {report['level_segments']} level, "
        f"{report['downhill_segments']} downhill "
        f"({report['clamped_steep_descents']} steeper than 45 deg, clamped)"
    )
    return 0
