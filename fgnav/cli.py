"""Command line: ``fgnav simulate | estimate | compare | view | bench``. Thin: parses, calls the library."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from fgnav.errors import FgnavInputError
from fgnav.methods import METHODS


def _parse_seeds(text: str | None) -> list[int] | None:
    """'1-5' -> [1..5]; '1,3,7' -> [1, 3, 7]."""
    if text is None:
        return None
    seeds: list[int] = []
    try:
        for part in text.split(","):
            if "-" in part:
                lo, hi = part.split("-", 1)
                seeds.extend(range(int(lo), int(hi) + 1))
            else:
                seeds.append(int(part))
    except ValueError:
        raise FgnavInputError(f"--seeds {text!r}: expected a range such as 1-5 or a list such as 1,3,7") from None
    if not seeds or min(seeds) < 0:
        raise FgnavInputError(f"--seeds {text!r}: expected non-negative seeds")
    return seeds


def _cmd_simulate(args) -> int:
    from fgnav.sim import simulate_to_file

    path, s = simulate_to_file(args.scenario, args.output, seed=args.seed, progress=not args.quiet)
    lo, mean, hi = s.sats_in_view
    print(f"{path}: {s.n_imu} IMU samples, {s.n_gnss} pseudoranges (satellites in view {lo:.0f}/{mean:.1f}/{hi:.0f} "
          f"min/mean/max), {s.n_star} star-tracker attitudes, {s.wall_time_s:.1f} s")
    return 0


def _estimator_options(args) -> dict:
    opts: dict = {}
    if args.method in ("batch", "batch-starvec", "isam2", "isam2-online", "fixedlag") and args.keyframe_interval:
        opts["keyframe_interval_s"] = args.keyframe_interval
    if args.method == "fixedlag" and args.lag is not None:
        opts["lag_s"] = args.lag
    if args.star_vectors:
        opts["use_star_vectors"] = True
    if args.live:
        from fgnav.evaluate.view import live_logger

        if args.method in ("batch", "batch-starvec"):
            raise FgnavInputError("--live streams an online estimate: use --method ekf, ekf-rts, isam2, "
                                  "isam2-online or fixedlag (batch solves once at the end)")

        opts["live"] = live_logger(args.run_log, method=args.method)
    return opts


def _cmd_estimate(args) -> int:
    from fgnav.estimate import write_estimate
    from fgnav.methods import PRODUCER, run_methods

    start = time.perf_counter()
    opts = _estimator_options(args)
    est = run_methods([args.method], args.run_log, progress=not args.quiet, **{PRODUCER[args.method]: opts})[
        args.method]
    path = write_estimate(args.output, est)
    n = len(est.t)
    sig = est.sigma_r[-1] if n else [float("nan")] * 3
    print(f"{path}: {args.method}, {n} epochs, final 1-sigma position {sum(x * x for x in sig) ** 0.5:.2f} m, "
          f"{time.perf_counter() - start:.1f} s")
    return 0


def _cmd_compare(args) -> int:
    from fgnav.evaluate.compare import run_compare

    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    seeds = _parse_seeds(args.seeds)
    out = Path(args.output)
    start = time.perf_counter()
    if len(args.input) == 1:
        run_compare(args.input[0], methods, out, seeds=seeds, jobs=args.jobs, progress=not args.quiet)
        print(f"{out / 'report.html'}, {out / 'metrics.json'}: {', '.join(methods)} "
              f"({time.perf_counter() - start:.0f} s)")
        return 0
    from fgnav.evaluate.index import write_index

    names = [Path(p).stem for p in args.input]
    if len(set(names)) != len(names):
        raise FgnavInputError(f"compare: inputs must have distinct file names, got {', '.join(args.input)}")
    for path, name in zip(args.input, names, strict=True):
        run_compare(path, methods, out / name, seeds=seeds, jobs=args.jobs, progress=not args.quiet)
    index = write_index(out, names)
    print(f"{index}, {out / 'metrics.json'}: {len(names)} inputs x {', '.join(methods)} "
          f"({time.perf_counter() - start:.0f} s)")
    return 0


def _cmd_view(args) -> int:
    from fgnav.evaluate.view import write_recording

    path = write_recording(args.run_log, args.estimates, args.output, spawn=args.spawn)
    print(f"{path}: recording written")
    return 0


def _cmd_bench(args) -> int:
    from fgnav.benchmark import run_benchmarks

    result = run_benchmarks(parts=args.parts.split(",") if args.parts else None, output=args.output)
    print(json.dumps(result, indent=2))
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The fgnav argument parser."""
    p = argparse.ArgumentParser(prog="fgnav", description="Spacecraft GPS/SINS/CNS navigation: simulate, "
                                "estimate (EKF and factor-graph smoothers), compare, view.")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("simulate", help="scenario TOML -> run log (HDF5)")
    s.add_argument("scenario")
    s.add_argument("-o", "--output", required=True)
    s.add_argument("--seed", type=int, default=None, help="override the scenario's seed")
    s.add_argument("-q", "--quiet", action="store_true")
    s.set_defaults(func=_cmd_simulate)

    e = sub.add_parser("estimate", help="run log -> estimate file")
    e.add_argument("run_log")
    e.add_argument("--method", required=True, choices=list(METHODS))
    e.add_argument("-o", "--output", required=True)
    e.add_argument("--keyframe-interval", type=float, default=None, help="smoother keyframe interval, s")
    e.add_argument("--lag", type=float, default=None, help="fixed-lag smoother lag, s")
    e.add_argument("--star-vectors", action="store_true", help="use /star_vectors instead of /star quaternions")
    e.add_argument("--live", action="store_true", help="stream the running estimate to a rerun viewer")
    e.add_argument("-q", "--quiet", action="store_true")
    e.set_defaults(func=_cmd_estimate)

    c = sub.add_parser("compare", help="scenario(s) or run log(s) -> estimates, metrics.json, report.html, recording")
    c.add_argument("input", nargs="+", help="scenario TOML or run log; several: OUT/<name>/ each + OUT/index.html")
    c.add_argument("--methods", default="ekf,ekf-rts,batch,isam2,isam2-online,fixedlag")
    c.add_argument("-o", "--output", required=True)
    c.add_argument("--seeds", default=None, help="e.g. 1-5: simulate and aggregate several seeds")
    c.add_argument("--jobs", type=int, default=2)
    c.add_argument("-q", "--quiet", action="store_true")
    c.set_defaults(func=_cmd_compare)

    v = sub.add_parser("view", help="run log and estimates -> rerun recording")
    v.add_argument("run_log")
    v.add_argument("estimates", nargs="*")
    v.add_argument("-o", "--output", default="recording.rrd")
    v.add_argument("--spawn", action="store_true", help="also spawn the rerun viewer")
    v.set_defaults(func=_cmd_view)

    b = sub.add_parser("bench", help="timing benchmarks, JSON out")
    b.add_argument("--parts", default=None, help="comma list: simulate,ekf,batch,isam2,fixedlag,star")
    b.add_argument("-o", "--output", default=None)
    b.set_defaults(func=_cmd_bench)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``fgnav`` console script."""
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except FgnavInputError as exc:
        print(f"fgnav: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
