"""The hard-case suite: where a factor graph should beat the best filter, measured against the same seeds.

For each case (``scenarios/hard/*.toml``) and seed: simulate, run every method, evaluate against the truth
(RMS and max error per window, NEES, detections of the injected faults). A case with ``[[fault]]`` tables is
run a second time without them (same seed, so the same noise) and every method's errors are compared with its
own fault-free run. The summary per case gives, over the seeds, the median and worst of each figure, the ratio
faulted / fault-free, the false exclusions of the fault-free runs, and the ratio of the graph's maximum
position error to the best filter-smoother's (``ekf-robust-rts``, else ``ekf-robust``).

    python tools/hard_cases.py --seeds 1-5 --control-seeds 1-2 --jobs 2 --runs-dir out/hard -o docs/hard_cases.json
    python tools/hard_cases.py --cases faulty_sky --seeds 1 --methods ekf,ekf-robust,batch -o /tmp/x.json

Run ``python ../shared/bench/native_chain.py`` beside it when quoting its times.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
import tomllib
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
HARD = ROOT / "scenarios" / "hard"
DEFAULT_CASES = ("cold_start", "burn_in_the_dark", "faulty_sky", "paper_continuous", "paper_outage")
DEFAULT_METHODS = ("ekf", "ekf-robust", "ekf-robust-rts", "batch", "isam2")
FILTER_SMOOTHERS = ("ekf-robust-rts", "ekf-robust")
GRAPHS = ("batch", "isam2")
WINDOW_FIGURES = {"pos_rms_m": 3, "pos_max_m": 3, "vel_rms_mps": 3, "vel_max_mps": 3, "att_rms_rad": 3,
                  "att_max_rad": 3}


def _seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out.extend(range(int(a), int(b) + 1) if b else [int(a)])
    return out


#: The controls: the paper's two modes, where the graph should tie with the best filter-smoother.
CONTROLS = {"paper_continuous": ROOT / "scenarios" / "lu2011_continuous.toml",
            "paper_outage": ROOT / "scenarios" / "lu2011_outage.toml"}


def _case_path(case: str) -> Path:
    path = Path(case)
    if path.suffix == ".toml":
        return path
    return CONTROLS.get(case, HARD / f"{case}.toml")


def _figures(result: dict) -> dict:
    out = {}
    for window in ("all", "signal_steady", "outage", "after_outage"):
        w = result.get(window) or {}
        if not w.get("n_samples"):
            continue
        out[window] = {k: (w[k][i] if isinstance(w.get(k), list) else None) for k, i in WINDOW_FIGURES.items()}
        out[window]["nees_pos"] = w.get("nees_pos")
    nees = result.get("nees") or {}
    out["nees"] = {k: (v or {}).get("mean") for k, v in nees.items()}
    return out


#: Methods that read their own configuration file (``--config-incremental``) instead of ``--config``.
INCREMENTAL = ("isam2", "isam2-online", "fixedlag")


def run_one(case: str, seed: int, variant: str, methods: tuple[str, ...], config: str | None,
            config_incremental: str | None = None) -> dict:
    """Simulate one case and seed (``variant`` "faulted" as written, "fault_free" without [[fault]]) and run
    and evaluate every method; returns the figures."""
    from fgnav.config import load_scenario, scenario_text_with
    from fgnav.evaluate.detections import detection_summary
    from fgnav.evaluate.metrics import evaluate_estimate
    from fgnav.methods import plan_runs, run_estimates
    from fgnav.navconfig import as_nav_config
    from fgnav.runlog import read_runlog, write_runlog
    from fgnav.sim import build_runlog

    path = _case_path(case)
    with tempfile.TemporaryDirectory(prefix="fgnav-hard-") as tmp:
        text = scenario_text_with(path, drop_tables=("fault",) if variant == "fault_free" else ())
        scen_path = Path(tmp) / path.name
        scen_path.write_text(text, encoding="utf-8")
        t0 = time.perf_counter()
        log, _ = build_runlog(load_scenario(scen_path), seed=seed)
        runlog_path = write_runlog(Path(tmp) / "run.h5", log)
        t_sim = time.perf_counter() - t0
        log = read_runlog(runlog_path)
        cfg = as_nav_config(config)
        cfg_inc = as_nav_config(config_incremental) if config_incremental else cfg
        out = {"case": case, "seed": seed, "variant": variant, "simulate_s": t_sim, "methods": {}}
        for run, wanted in plan_runs(list(methods)).items():
            t1 = time.perf_counter()
            try:
                ests = run_estimates(run, runlog_path, cfg_inc if run in INCREMENTAL else cfg)
            except Exception as exc:  # a method that fails is a figure too
                for name in wanted:
                    out["methods"][name] = {"error": f"{type(exc).__name__}: {exc}"}
                continue
            wall = time.perf_counter() - t1
            for name in wanted:
                est = ests[name]
                result, _, _ = evaluate_estimate(log, est)
                out["methods"][name] = {**_figures(result), "detections": detection_summary(log, est),
                                        "run_wall_s": wall}
    return out


def _get(run: dict, method: str, window: str, key: str) -> float:
    v = ((run["methods"].get(method) or {}).get(window) or {}).get(key)
    return float("nan") if v is None else float(v)


def _stats(values: list[float]) -> dict:
    a = np.asarray(values, float)
    a = a[np.isfinite(a)]
    if not a.size:
        return {"median": None, "max": None, "n": 0}
    return {"median": float(np.median(a)), "max": float(np.max(a)), "n": int(a.size)}


def summarise(runs: list[dict], methods: tuple[str, ...]) -> dict:
    """Per case: per method the median/worst figures over seeds, faulted/fault-free ratios, detections; the
    graph / best filter-smoother ratio of the maximum position error (window "all")."""
    cases: dict[str, dict] = {}
    for case in sorted({r["case"] for r in runs}):
        faulted = {r["seed"]: r for r in runs if r["case"] == case and r["variant"] == "faulted"}
        clean = {r["seed"]: r for r in runs if r["case"] == case and r["variant"] == "fault_free"}
        summ: dict = {"seeds": sorted(faulted), "methods": {}}
        for m in methods:
            ms: dict = {}
            for window in ("all", "signal_steady", "outage"):
                for key in ("pos_rms_m", "pos_max_m", "vel_rms_mps", "vel_max_mps", "att_rms_rad", "att_max_rad",
                            "nees_pos"):
                    ms[f"{window}.{key}"] = _stats([_get(r, m, window, key) for r in faulted.values()])
            if clean:
                for key in ("pos_rms_m", "pos_max_m"):
                    ratios = [_get(faulted[s], m, "all", key) / _get(clean[s], m, "all", key)
                              for s in faulted if s in clean]
                    ms[f"fault_over_fault_free.{key}"] = _stats(ratios)
                fe = [((clean[s]["methods"].get(m) or {}).get("detections") or {}).get("pseudorange", {})
                      .get("false_epoch_fraction") for s in clean]
                ms["fault_free_false_epoch_fraction"] = _stats([np.nan if v is None else v for v in fe])
            det: dict = {}
            for r in faulted.values():
                for kind, d in ((r["methods"].get(m) or {}).get("detections") or {}).items():
                    acc = det.setdefault(kind, {})
                    for k, v in d.items():
                        if isinstance(v, int):
                            acc[k] = acc.get(k, 0) + v
            ms["detections_total"] = det
            errors = [(r["methods"].get(m) or {}).get("error") for r in faulted.values()]
            ms["errors"] = [e for e in errors if e]
            summ["methods"][m] = ms
        best = [f for f in FILTER_SMOOTHERS if f in methods]
        for g in (g for g in GRAPHS if g in methods):
            if not best:
                break
            ratios = [_get(r, g, "all", "pos_max_m") / _get(r, best[0], "all", "pos_max_m") for r in faulted.values()]
            summ[f"{g}_over_{best[0]}.pos_max_m"] = _stats(ratios)
            for key in ("pos_rms_m", "vel_max_mps", "att_max_rad", "att_rms_rad"):
                ratios = [_get(r, g, "all", key) / _get(r, best[0], "all", key) for r in faulted.values()]
                summ[f"{g}_over_{best[0]}.{key}"] = _stats(ratios)
        cases[case] = summ
    return cases


def _has_faults(case: str) -> bool:
    return bool(tomllib.loads(_case_path(case).read_text(encoding="utf-8")).get("fault"))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default=",".join(DEFAULT_CASES))
    ap.add_argument("--seeds", default="1-5")
    ap.add_argument("--methods", default=",".join(DEFAULT_METHODS))
    ap.add_argument("--config", default=str(HARD / "nav_hard.toml"))
    ap.add_argument("--config-incremental", default=str(HARD / "nav_hard_incremental.toml"))
    ap.add_argument("--control-seeds", default=None, help="seeds of the paper controls (default: --seeds)")
    ap.add_argument("--runs-dir", default=None, help="keep one file per finished run here and resume from them")
    ap.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1))
    ap.add_argument("-o", "--output", default=None)
    args = ap.parse_args(argv)
    cases = [c for c in args.cases.split(",") if c]
    methods = tuple(m for m in args.methods.split(",") if m)
    control_seeds = _seeds(args.control_seeds) if args.control_seeds else _seeds(args.seeds)
    tasks = [(c, s, v) for c in cases for s in (control_seeds if c in CONTROLS else _seeds(args.seeds))
             for v in (("faulted", "fault_free") if _has_faults(c) else ("faulted",))]
    t0 = time.perf_counter()
    # one file per finished run: a killed suite resumes where it stopped with the same command
    run_dir = Path(args.runs_dir) if args.runs_dir else None
    runs = []
    if run_dir is not None:
        run_dir.mkdir(parents=True, exist_ok=True)
        done = {(r["case"], r["seed"], r["variant"]): r for r in
                (json.loads(f.read_text(encoding="utf-8")) for f in sorted(run_dir.glob("*.json")))}
        runs = [done[t] for t in tasks if t in done]
        tasks = [t for t in tasks if t not in done]
    with ProcessPoolExecutor(max_workers=max(args.jobs, 1)) as pool:
        futures = {pool.submit(run_one, c, s, v, methods, args.config, args.config_incremental): (c, s, v)
                   for c, s, v in tasks}
        for fut in as_completed(futures):
            c, s, v = futures[fut]
            run = fut.result()
            runs.append(run)
            if run_dir is not None:
                out_run = run_dir / f"{c}_{s}_{v}.json"
                tmp_run = out_run.with_name(out_run.name + ".tmp")
                tmp_run.write_text(json.dumps(run, default=float), encoding="utf-8")
                os.replace(tmp_run, out_run)
            figs = {m: (run["methods"][m].get("all") or {}).get("pos_max_m") for m in methods}
            print(f"{c} seed {s} {v}: max 3-D position error " + ", ".join(
                f"{m} {v_:.3g} m" if isinstance(v_, float) else f"{m} -" for m, v_ in figs.items()),
                file=sys.stderr, flush=True)
    def shown(path: str) -> str:
        return os.path.relpath(path, ROOT) if Path(path).is_absolute() else path

    doc = {"cases": summarise(runs, methods), "runs": sorted(runs, key=lambda r: (r["case"], r["seed"], r["variant"])),
           "methods": list(methods), "config": shown(args.config),
           "config_incremental": shown(args.config_incremental), "wall_time_s": time.perf_counter() - t0,
           "jobs": args.jobs}
    text = json.dumps(doc, indent=1, default=float)
    if args.output:
        out = Path(args.output)
        tmp = out.with_name(out.name + ".tmp")
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, out)
    else:
        print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
