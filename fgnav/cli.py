"""Command line: ``fgnav simulate | import | estimate | compare | campaign | campaign-report | evaluate | regress |
info | export | view | bench``.

Thin: parses, calls the library. Progress bars only when stderr is a terminal; otherwise one line per stage.
Exit codes: 0 done, 1 ``regress`` found a figure worse than its baseline, 2 bad input (one-line error).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from fgnav import __version__
from fgnav.errors import FgnavInputError
from fgnav.methods import DEFAULT_FREE_FALL_METHODS, DEFAULT_METHODS, REGISTRY

#: CLI flags that override one estimator option: flag -> (option field, argparse destination).
OPTION_FLAGS = {"--keyframe-interval": "keyframe_interval_s", "--lag": "lag_s", "--star-vectors": "use_star_vectors"}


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


def _bars(args) -> bool:
    """Progress bars: asked for (not --quiet) and stderr is a terminal (a log file gets stage lines)."""
    return not args.quiet and sys.stderr.isatty()


def _stage(args, text: str) -> None:
    """One line on stderr for a stage when no progress bar shows it."""
    if not args.quiet and not sys.stderr.isatty():
        print(f"fgnav: {text}", file=sys.stderr, flush=True)


def _cmd_simulate(args) -> int:
    from fgnav.sim import simulate_to_file

    _stage(args, f"simulate {args.scenario} -> {args.output}")
    path, s = simulate_to_file(args.scenario, args.output, seed=args.seed, progress=_bars(args))
    lo, mean, hi = s.sats_in_view
    print(f"{path}: {s.n_imu} IMU samples, {s.n_gnss} pseudoranges (satellites in view {lo:.0f}/{mean:.1f}/{hi:.0f} "
          f"min/mean/max), {s.n_star} star-tracker attitudes, {s.n_obs} observation records, {s.wall_time_s:.1f} s")
    return 0


def _cmd_import(args) -> int:
    from fgnav.importer import ImportInputs, import_obs, parse_vector

    start = time.perf_counter()
    inputs = ImportInputs(obs=args.obs, sp3=args.sp3, clk=args.clk, nav=args.nav, antex=args.antex, p1c1=args.dcb,
                          p1p2=args.dcb_p1p2, antenna_offset_b=parse_vector(args.antenna_offset, "--antenna-offset"),
                          attitude=args.attitude)
    for flag, value in (("OBS", args.obs), ("--sp3", args.sp3), ("--clk", args.clk), ("--nav", args.nav),
                        ("--antex", args.antex), ("--dcb", args.dcb), ("--dcb-p1p2", args.dcb_p1p2)):
        if value is not None and not Path(value).is_file():
            raise FgnavInputError(f"{value}: {flag} file not found")
    _stage(args, f"import {args.obs} -> {args.output}")
    path = import_obs(inputs, args.output)
    from fgnav.runlog import read_runlog

    log = read_runlog(path, load_truth=False)
    obs = log.obs
    print(f"{path}: {len(obs)} observation records, {len(set(obs.t.tolist()))} epochs, "
          f"{len(set(obs.prn[obs.gps_rows()].tolist()))} GPS satellites, time tags {obs.spec.time_tags} "
          f"({time.perf_counter() - start:.1f} s)")
    return 0


def _nav_config(args):
    """The navigation configuration of ``--config`` (every default without it)."""
    from fgnav.navconfig import NavConfig, load_nav_config

    return load_nav_config(args.config) if args.config else NavConfig()


def _estimate_config(args):
    """``--config`` with the option flags on top, each refused for a method that has no such option."""
    from fgnav.methods import with_option

    config = _nav_config(args)
    given = {"--keyframe-interval": args.keyframe_interval, "--lag": args.lag,
             "--star-vectors": True if args.star_vectors else None}
    for flag, value in given.items():
        if value is not None:
            config = with_option(args.method, config, OPTION_FLAGS[flag], value, flag)
    return config


def _cmd_estimate(args) -> int:
    from fgnav.estimate import write_estimate
    from fgnav.methods import method_spec, run_estimates

    start = time.perf_counter()
    spec = method_spec(args.method)
    config = _estimate_config(args)
    live = None
    if args.live:
        if not spec.online:
            online = ", ".join(m for m, s in REGISTRY.items() if s.online)
            raise FgnavInputError(f"--live streams an online estimate: use --method {online} "
                                  f"({args.method} solves once at the end)")
        from fgnav.evaluate.view import live_logger

        live = live_logger(args.run_log, method=args.method)
    _stage(args, f"estimate {args.run_log} with {args.method} -> {args.output}")
    try:
        est = run_estimates(args.method, args.run_log, config, progress=_bars(args), live=live)[args.method]
    finally:
        if live is not None:
            live.close()
    path = write_estimate(args.output, est)
    n = len(est.t)
    sig = est.sigma_r[-1] if n else [float("nan")] * 3
    print(f"{path}: {args.method}, {n} epochs, final 1-sigma position {sum(x * x for x in sig) ** 0.5:.2f} m, "
          f"{time.perf_counter() - start:.1f} s")
    return 0


def _cmd_compare(args) -> int:
    from fgnav.pipeline import run_compare, run_compares

    methods = None if args.methods is None else [m.strip() for m in args.methods.split(",") if m.strip()]
    seeds = _parse_seeds(args.seeds)
    if args.jobs is not None and args.jobs < 1:
        raise FgnavInputError(f"--jobs {args.jobs}: expected at least 1 worker process")
    # Without --config an import recipe's own navigation sections apply (None lets the pipeline choose).
    config = _nav_config(args) if args.config else None
    out = Path(args.output)
    start = time.perf_counter()
    common = {"seeds": seeds, "jobs": args.jobs, "progress": not args.quiet, "config": config,
              "reference": _reference(args)}
    if len(args.input) == 1:
        doc = run_compare(args.input[0], methods, out, **common)
        print(f"{out / 'report.html'}, {out / 'metrics.json'}: {', '.join(doc['methods'])} "
              f"({time.perf_counter() - start:.0f} s)")
        return 0
    # several inputs: one pool of workers for all their runs, OUT/<name>/ each, then OUT/index.html
    names = [Path(p).stem for p in args.input]
    run_compares(args.input, methods, out, names, **common)
    index = out / "index.html"
    print(f"{index}, {out / 'metrics.json'}: {len(names)} inputs x {', '.join(methods or ['default methods'])} "
          f"({time.perf_counter() - start:.0f} s)")
    return 0


def _cmd_campaign(args) -> int:
    from fgnav.campaign.engine import CampaignInterrupted, run_campaign
    from fgnav.campaign.report import write_campaign_report

    methods = [m.strip() for m in (args.methods or "ekf,batch").split(",") if m.strip()]
    bad = [m for m in methods if m not in REGISTRY]
    if bad or not methods:
        raise FgnavInputError(f"--methods {args.methods!r}: valid methods are {', '.join(REGISTRY)}")
    if args.runs is None and args.only is None:
        raise FgnavInputError("campaign: give --runs N (indices 0..N-1) or --only 3,17,42")
    if args.runs is not None and args.runs < 1:
        raise FgnavInputError(f"--runs {args.runs}: expected at least 1 run")
    if args.workers is not None and args.workers < 1:
        raise FgnavInputError(f"--workers {args.workers}: expected at least 1 worker process")
    if args.scheduler and args.workers:
        raise FgnavInputError("--scheduler and --workers: the scheduler's workers do the work; give one of them")
    if not Path(args.scenario).is_file():
        raise FgnavInputError(f"{args.scenario}: scenario file not found")
    runs = _parse_seeds(args.only) if args.only else args.runs
    try:
        outcome = run_campaign(args.scenario, args.output, runs, methods, _nav_config(args),
                               scheduler=args.scheduler, workers=args.workers, budget=args.budget, keep=args.keep,
                               progress=not args.quiet)
    except CampaignInterrupted:
        print(f"fgnav: campaign interrupted; finished runs are in {args.output}/runs, the same command resumes",
              file=sys.stderr)
        return 130
    summary = write_campaign_report(args.output)
    print(f"{args.output}: {len(outcome.computed)} runs computed, {len(outcome.skipped)} already there, "
          f"{len(outcome.failed)} failed ({outcome.wall_time_s:.0f} s); report {Path(args.output) / 'report.html'}")
    for m, e in summary["methods"].items():
        a = e["anees"]
        print(f"  {m}: ANEES " + ", ".join(f"{b} {a[b]['value']:.2f} [{a[b]['lower95']:.2f}, {a[b]['upper95']:.2f}]"
                                          for b in ("pos", "vel", "att") if a.get(b, {}).get("value") is not None))
    return 1 if outcome.failed else 0


def _cmd_campaign_report(args) -> int:
    from fgnav.campaign.report import write_campaign_report

    summary = write_campaign_report(args.folder)
    print(f"{Path(args.folder) / 'report.html'}, {Path(args.folder) / 'summary.json'}: {summary['n_runs']} runs")
    return 0


def _reference(args):
    """The ``--reference`` of compare / evaluate as a ReferenceSpec (None without it)."""
    from fgnav.evaluate.compare import ReferenceSpec

    if args.reference is None:
        if args.window is not None or args.reference_satellite is not None:
            raise FgnavInputError("--window and --reference-satellite need --reference REF")
        return None
    if not Path(args.reference).is_file():
        raise FgnavInputError(f"{args.reference}: --reference file not found")
    return ReferenceSpec(args.reference, args.reference_satellite, args.window)


def _cmd_evaluate(args) -> int:
    from fgnav.evaluate.compare import evaluate_files_to_json

    reference = _reference(args)
    doc = evaluate_files_to_json(args.run_log, args.estimates, args.output, reference)
    against = f"the reference {args.reference}" if reference else args.run_log
    print(f"{args.output}: metrics of {', '.join(doc['methods'])} against {against}")
    return 0


def _read_metrics(path: str, flag: str) -> dict:
    try:
        return json.loads(Path(path).read_text())
    except OSError as exc:
        raise FgnavInputError(f"{path}: cannot read {flag} ({exc.strerror})") from None
    except json.JSONDecodeError as exc:
        raise FgnavInputError(f"{path}: {flag} is not JSON ({exc})") from None


def _cmd_regress(args) -> int:
    from fgnav.evaluate.regress import figures, parse_tolerance, regressions

    try:
        tolerance = parse_tolerance(args.tolerance)
    except ValueError:
        raise FgnavInputError(f"--tolerance {args.tolerance!r}: expected a fraction or a percentage such as "
                              "10%") from None
    new, baseline = _read_metrics(args.metrics, "metrics"), _read_metrics(args.baseline, "--baseline")
    n_figures = len(figures(baseline))
    if n_figures == 0:
        raise FgnavInputError(f"{args.baseline}: --baseline holds no method figures (expected a metrics.json)")
    worse = regressions(new, baseline, tolerance)
    for line in worse:
        print(f"worse: {line}")
    print(f"{args.metrics}: {len(worse)} of {n_figures} figures worse than {args.baseline} beyond {tolerance:.0%}")
    return 1 if worse else 0


def _cmd_info(args) -> int:
    from fgnav.fileinfo import describe_file

    print("\n".join(describe_file(args.file)))
    return 0


def _cmd_export(args) -> int:
    from fgnav.export import export_estimate

    out = args.output or str(Path(args.estimate).with_suffix(f".{args.format}"))
    print(f"{export_estimate(args.estimate, out, args.format)}: {args.format}")
    return 0


def _cmd_view(args) -> int:
    from fgnav.evaluate.view import write_recording

    path = write_recording(args.run_log, args.estimates, args.output, spawn=args.spawn)
    print(f"{path}: recording written")
    return 0


def _cmd_bench(args) -> int:
    from fgnav.benchmark import run_benchmarks, run_scaling

    parts = args.parts.split(",") if args.parts else None
    if args.durations:
        result = run_scaling([float(d) for d in args.durations.split(",")], parts, args.output)
    else:
        result = run_benchmarks(parts=parts, output=args.output)
    print(json.dumps(result, indent=2))
    return 0


def _add_config(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", default=None, metavar="NAV.toml",
                   help="estimator configuration (sections [ekf], [smoother], [isam2], [fixedlag]; "
                        "see scenarios/nav_default.toml)")


def _add_reference(p: argparse.ArgumentParser) -> None:
    p.add_argument("--reference", default=None, metavar="REF",
                   help="judge against this reference orbit instead of /truth: SP3 or POD CSV "
                        "(D/M/YYYY,HH:MM:SS,X,Y,Z,VX,VY,VZ in km, dm/s, Earth-fixed)")
    p.add_argument("--reference-satellite", default=None, metavar="ID",
                   help="SP3 satellite ID of the reference (e.g. L51; default: the file's only satellite)")
    p.add_argument("--window", default=None, metavar="START,END",
                   help="evaluation window: seconds of the log or HH:MM-HH:MM of its day "
                        "(default: the reference's span)")


def build_parser() -> argparse.ArgumentParser:
    """The fgnav argument parser."""
    p = argparse.ArgumentParser(prog="fgnav", description="Spacecraft GPS/SINS/CNS navigation: simulate, "
                                "estimate (EKF and factor-graph smoothers), compare, view.")
    p.add_argument("--version", action="version", version=f"fgnav {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("simulate", help="scenario TOML -> run log (HDF5)")
    s.add_argument("scenario")
    s.add_argument("-o", "--output", required=True)
    s.add_argument("--seed", type=int, default=None, help="override the scenario's seed")
    s.add_argument("-q", "--quiet", action="store_true")
    s.set_defaults(func=_cmd_simulate)

    m = sub.add_parser("import", help="RINEX observation file + products -> run log (HDF5)")
    m.add_argument("obs", help="RINEX 2.x/3.x observation file (plain, gzip, .Z or Hatanaka)")
    m.add_argument("--sp3", default=None, help="precise orbits and clocks (SP3)")
    m.add_argument("--clk", default=None, help="RINEX clock file (satellite clocks replacing the SP3 ones)")
    m.add_argument("--nav", default=None, help="RINEX navigation file (broadcast ephemeris)")
    m.add_argument("--antex", default=None, help="ANTEX file: satellite antenna phase-centre offsets")
    m.add_argument("--dcb", default=None, help="P1-C1 code biases of the satellites (CODE DCB file)")
    m.add_argument("--dcb-p1p2", default=None, help="P1-P2 code biases (kept in the products; optional)")
    m.add_argument("--antenna-offset", default="0,0,0", metavar="X,Y,Z",
                   help="receiver antenna phase centre minus centre of mass, body frame, m")
    m.add_argument("--attitude", default="lvlh", choices=["nominal-leading", "nominal-trailing", "lvlh"],
                   help="nominal attitude of the body frame (the antenna offset rotates with it)")
    m.add_argument("-o", "--output", required=True)
    m.add_argument("-q", "--quiet", action="store_true")
    m.set_defaults(func=_cmd_import)

    e = sub.add_parser("estimate", help="run log -> estimate file")
    e.add_argument("run_log")
    e.add_argument("--method", required=True, choices=list(REGISTRY))
    e.add_argument("-o", "--output", required=True)
    _add_config(e)
    e.add_argument("--keyframe-interval", type=float, default=None,
                   help="smoother keyframe interval, s (overrides [smoother].keyframe_interval_s)")
    e.add_argument("--lag", type=float, default=None, help="fixed-lag window, s (overrides [fixedlag].lag_s)")
    e.add_argument("--star-vectors", action="store_true", help="use /star_vectors instead of /star quaternions")
    e.add_argument("--live", action="store_true", help="stream the running estimate to a rerun viewer")
    e.add_argument("-q", "--quiet", action="store_true")
    e.set_defaults(func=_cmd_estimate)

    c = sub.add_parser("compare", help="scenario(s) or run log(s) -> estimates, metrics.json, report.html, recording")
    c.add_argument("input", nargs="+", help="scenario TOML or run log; several: OUT/<name>/ each + OUT/index.html")
    c.add_argument("--methods", default=None, help=f"comma list of {', '.join(REGISTRY)} (default: "
                   f"{','.join(DEFAULT_METHODS)}; for a GPS-only log {','.join(DEFAULT_FREE_FALL_METHODS)})")
    c.add_argument("-o", "--output", required=True)
    _add_config(c)
    c.add_argument("--seeds", default=None, help="e.g. 1-5: simulate and aggregate several seeds")
    c.add_argument("--jobs", type=int, default=None, help="worker processes (default: the cores available)")
    _add_reference(c)
    c.add_argument("-q", "--quiet", action="store_true")
    c.set_defaults(func=_cmd_compare)

    cp = sub.add_parser("campaign", help="Monte Carlo campaign on dask.distributed -> DIR/runs, summary.json, "
                        "report.html")
    cp.add_argument("scenario", help="scenario TOML (its [campaign] table: seed, grid_s, [[campaign.dispersion]])")
    cp.add_argument("--runs", type=int, default=None, help="runs 0..N-1 (a finished run is never recomputed)")
    cp.add_argument("--only", default=None, metavar="INDICES", help="only these run indices, e.g. 3,17,40-45")
    cp.add_argument("--methods", default=None, help="comma list of methods (default: ekf,batch)")
    _add_config(cp)
    cp.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                    help="an existing dask scheduler (started with `dask scheduler` and `dask worker`)")
    cp.add_argument("--workers", type=int, default=None,
                    help="worker processes of the local cluster (default: the cores available)")
    cp.add_argument("--budget", action="store_true",
                    help="error budget: every error source alone, all together and none, per run")
    cp.add_argument("--keep", action="store_true", help="keep each run's run log and estimates in DIR/kept")
    cp.add_argument("-o", "--output", required=True, metavar="DIR")
    cp.add_argument("-q", "--quiet", action="store_true")
    cp.set_defaults(func=_cmd_campaign)

    cr = sub.add_parser("campaign-report", help="campaign run files -> summary.json, report.html")
    cr.add_argument("folder", metavar="DIR")
    cr.set_defaults(func=_cmd_campaign_report)

    ev = sub.add_parser("evaluate", help="run log and estimate files -> metrics.json (nothing is re-run)")
    ev.add_argument("run_log")
    ev.add_argument("estimates", nargs="+")
    ev.add_argument("-o", "--output", required=True,
                    help="metrics .json file, or a folder for metrics.json and report.html")
    _add_reference(ev)
    ev.set_defaults(func=_cmd_evaluate)

    r = sub.add_parser("regress", help="exit 1 naming every figure worse than a baseline metrics.json")
    r.add_argument("metrics")
    r.add_argument("--baseline", required=True)
    r.add_argument("--tolerance", default="10%", help="allowed worsening, e.g. 10%% or 0.1 (default 10%%)")
    r.set_defaults(func=_cmd_regress)

    i = sub.add_parser("info", help="what a run log or an estimate file holds")
    i.add_argument("file")
    i.set_defaults(func=_cmd_info)

    x = sub.add_parser("export", help="estimate file -> CSV or TUM trajectory text")
    x.add_argument("estimate")
    x.add_argument("--format", required=True, choices=["csv", "tum"])
    x.add_argument("-o", "--output", default=None, help="default: the estimate's name with .csv or .tum")
    x.set_defaults(func=_cmd_export)

    v = sub.add_parser("view", help="run log and estimates -> rerun recording")
    v.add_argument("run_log")
    v.add_argument("estimates", nargs="*")
    v.add_argument("-o", "--output", default="recording.rrd")
    v.add_argument("--spawn", action="store_true", help="also spawn the rerun viewer")
    v.set_defaults(func=_cmd_view)

    b = sub.add_parser("bench", help="timing benchmarks, JSON out")
    b.add_argument("--parts", default=None, help="comma list: simulate,ekf,ekf-rts,batch,isam2,fixedlag")
    b.add_argument("--durations", default=None, metavar="S,S,...",
                   help="run lengths (s): the parts at each and their time and memory fitted as a power of it")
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
