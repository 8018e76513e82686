"""`offboard` command line: demo | bench | compare."""
from __future__ import annotations

import argparse
import json
import sys


def _cmd_demo(args) -> int:
    """In-process closed loop on the paper's helix (until the daemon lands, the main job)."""
    import numpy as np

    from offboard.config import ConfigError
    from offboard.control.closed_loop import fly_paper_helix
    from offboard.control.mpc import ControllerConfig
    from offboard.model.params import VehicleParams

    try:
        params = VehicleParams.load(args.vehicle)
        config = ControllerConfig.load(args.controller)
    except ConfigError as exc:
        print(f"offboard: config error: {exc}", file=sys.stderr)
        return 2
    rows = []
    for ref in ("flatness", "zero_angle"):
        run = fly_paper_helix(params, config.with_(reference=ref), duration_s=args.duration)
        solve = run.solve_ms[1:]
        rows.append({
            "reference": ref,
            "rmse_pos_m": run.rmse_pos_m(5.0),
            "max_err_pos_m": float(run.position_error_m()[run.t_s >= 5.0].max()),
            "solve_ms_median": float(np.median(solve)),
            "solve_ms_p99": float(np.percentile(solve, 99)),
            "applied_within_bounds": bool(np.all(run.u >= params.u_min) and np.all(run.u <= params.u_max)),
            "plan_violation_max": float(run.plan_violation.max()),
            "finite": bool(np.all(np.isfinite(run.x))),
        })
    if args.json:
        print(json.dumps({"scenario": "paper helix Eq. (26), in-process", "duration_s": args.duration,
                          "runs": rows}))
    else:
        print(f"iLQR-MPC on the paper's helix, {args.duration:.0f} s, in-process (perfect model)")
        print(f"{'reference':<11} {'RMSE t>=5s':>12} {'max err':>10} {'solve med':>10} {'p99':>8}")
        for r in rows:
            print(f"{r['reference']:<11} {r['rmse_pos_m'] * 1e3:>9.3f} mm {r['max_err_pos_m'] * 1e3:>7.3f} mm "
                  f"{r['solve_ms_median']:>7.3f} ms {r['solve_ms_p99']:>5.3f} ms")
    return 0


def _cmd_bench(args) -> int:
    from offboard.bench import run_bench

    result = run_bench(duration_s=args.duration, repeats=args.repeats, reference=args.reference,
                       tau=args.tau, cold_start=args.cold_start)
    if args.json:
        print(json.dumps(result))
    else:
        for k, v in result.items():
            print(f"{k}: {v}")
    return 0


def _cmd_compare(argv) -> int:
    from offboard import compare

    return compare.main(argv)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "compare":
        return _cmd_compare(argv[1:])
    p = argparse.ArgumentParser(prog="offboard", description=__doc__)
    sub = p.add_subparsers(dest="cmd", required=True)
    d = sub.add_parser("demo", help="fly the paper's helix with iLQR-MPC and print the result")
    d.add_argument("--vehicle", help="vehicle YAML (default config/vehicle.yaml)")
    d.add_argument("--controller", help="controller YAML (default config/controller.yaml)")
    d.add_argument("--duration", type=float, default=20.0, help="flight time in s (default 20)")
    d.add_argument("--json", action="store_true", help="print one JSON object")
    b = sub.add_parser("bench", help="time MPC steps on the paper's helix (N=40, 2 iterations)")
    b.add_argument("--duration", type=float, default=20.0)
    b.add_argument("--repeats", type=int, default=5, help="closed-loop flights to time (default 5)")
    b.add_argument("--reference", default="zero_angle", choices=("zero_angle", "flatness"))
    b.add_argument("--tau", default=None, choices=("decaying", "paper_literal", "uniform"))
    b.add_argument("--cold-start", action="store_true",
                   help="also time first import + compile in fresh processes (empty / warm numba cache)")
    b.add_argument("--json", action="store_true")
    sub.add_parser("compare", help="reproduce the paper's Section IV (see `offboard compare --help`)")
    args = p.parse_args(argv)
    if args.cmd == "demo":
        return _cmd_demo(args)
    if args.cmd == "bench":
        return _cmd_bench(args)
    return 2


if __name__ == "__main__":
    sys.exit(main())
