"""Error against time on the Cornell box: Troupe (uniform and adaptive), Mitsuba 3 (llvm_ad_rgb) and Cycles (CPU).

    .venv/bin/python benchmarks/error_vs_time.py                  # every renderer, then the table and chart
    .venv/bin/python benchmarks/error_vs_time.py --only mitsuba   # re-run some, keep the others' rows
    .venv/bin/python benchmarks/error_vs_time.py --make-reference 2048
    .venv/bin/python benchmarks/error_vs_time.py --paper-scenes office soda conference   # adaptive vs uniform

Each renderer renders a series of sample counts (adaptive Troupe: a series of noise thresholds) of the same
Cornell box at 256², max depth 6, one after another on this machine; each render's wall time and CPU time are
measured as in benchmarks/speed.py (after a warm-up render; scene loading outside; Troupe's CPU time is its
workers' plus the master's) and its relative MSE (`anchors.relative_mse`) against two references: Mitsuba's
16384-spp render (../shared/refs) and a high-sample Troupe render (benchmarks/results/cornell-troupe-<N>spp.exr),
so that no renderer is judged only against its own kind of bias. The rows go to
benchmarks/results/error_vs_time-cornell.csv (rows of renderers not re-run are kept), the chart (relMSE against
wall seconds and against CPU seconds, log-log, one line per renderer) to error_vs_time-cornell.png, and the table
of times to relMSE 1e-2 and 1e-3 (log-log interpolation between the two points around it) is printed as Markdown.

Renderers: `mitsuba`, `cycles` (each render in a fresh process, see anchors.py), `troupe-1` and `troupe-all`
(LocalEngine with 1 actor and one per core, uniform, Troupe's default Sobol sampler), `troupe-all-independent` (the
same with independent random numbers, as Mitsuba's default sampler draws them), `troupe-1-adaptive` and
`troupe-all-adaptive` (the same engines, adaptive sampling: backend/frame/adaptive.py), `tracer` and `tracer-adaptive`
(the tracer alone in this process, no actors: uniform and adaptive compared with nothing else in between).

`--paper-scenes` instead renders the paper's scenes at 128×96 with the tracer alone (uniform and adaptive), Mitsuba 3
and Cycles (as benchmarks/scene_anchors.py converts them), each against a 1024-spp Troupe reference of its own
(rendered once into benchmarks/results, named by the scene's content), and writes error_vs_time-paper.csv and the
chart error_vs_time-paper.png.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import os
import shlex
import subprocess
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

BENCHMARKS = Path(__file__).resolve().parent
REPO = BENCHMARKS.parent
RESULTS = BENCHMARKS / "results"
sys.path.insert(0, str(BENCHMARKS))
import anchors  # noqa: E402
import speed  # noqa: E402

CSV_PATH = RESULTS / "error_vs_time-cornell.csv"
CHART_PATH = RESULTS / "error_vs_time-cornell.png"
# Every render's image, so that rows measured before the Troupe reference existed can be scored against it later.
IMAGE_CACHE = Path(tempfile.gettempdir()) / "troupe-error-vs-time"
REFERENCE_SEED = 7919  # the Troupe reference's seed: no series shares its random numbers
TARGETS = (1e-2, 1e-3)
UNIFORM = [4, 16, 32, 64, 128, 256]
ANCHOR_SPP = [4, 16, 64, 256, 1024]
THRESHOLDS = [0.07, 0.04, 0.025]
ADAPTIVE_CAP, ADAPTIVE_MIN_SPP = 1024, 16
RENDERERS = ("mitsuba", "cycles", "troupe-1", "troupe-all", "troupe-all-independent", "troupe-1-adaptive",
             "troupe-all-adaptive", "tracer", "tracer-adaptive")
LABELS = {"mitsuba": "Mitsuba 3 llvm_ad_rgb", "cycles": "Cycles (CPU)", "troupe-1": "Troupe, 1 actor",
          "troupe-all": "Troupe, all cores", "troupe-all-independent": "Troupe, all cores, independent sampler",
          "troupe-1-adaptive": "Troupe, 1 actor, adaptive",
          "troupe-all-adaptive": "Troupe, all cores, adaptive", "tracer": "Troupe's tracer alone",
          "tracer-adaptive": "Troupe's tracer alone, adaptive"}
FIELDS = ["renderer", "spp", "noise_threshold", "seconds", "cpu_seconds", "paths", "relmse_mitsuba_ref",
          "relmse_troupe_ref", "mean_r", "mean_g", "mean_b", "load_average", "date"]


# --- the references ------------------------------------------------------------------------------------------------

def troupe_reference_path() -> Path | None:
    """The highest-spp Troupe reference in benchmarks/results, if any."""
    found = sorted(RESULTS.glob("cornell-troupe-*spp.exr"), key=lambda p: int(p.stem.split("-")[-1][:-3]))
    return found[-1] if found else None


def make_troupe_reference(spp: int, max_depth: int) -> Path:
    """Render the Troupe reference with one actor per core and write it to benchmarks/results."""
    from troupe.backend.engines.local import LocalEngine
    from troupe.backend.scene.usd_loader import load_usd
    from troupe.backend.render.work import RenderSettings

    scene = load_usd(speed.CORNELL_USD)
    with LocalEngine() as engine:
        result = engine.render(scene, RenderSettings(256, 256, spp, max_depth, REFERENCE_SEED))
    path = RESULTS / f"cornell-troupe-{spp}spp.exr"
    anchors.write_exr(path, result.image)
    print(f"wrote {path} ({result.seconds:.0f} s, {result.actors} actors)", file=sys.stderr)
    return path


def references() -> dict[str, np.ndarray]:
    refs = {"mitsuba": anchors.read_exr(anchors.MITSUBA_REFERENCE)}
    troupe = troupe_reference_path()
    if troupe is not None:
        refs["troupe"] = anchors.read_exr(troupe)
    return refs


def _row(renderer: str, image: np.ndarray, seconds: float, cpu_seconds: float, paths: int, refs: dict, *,
         spp: int | str = "", threshold: float | str = "") -> dict:
    if not np.isfinite(image).all():
        raise RuntimeError(f"{renderer} returned non-finite pixels")
    mean = anchors.channel_means(image)
    row = {"renderer": renderer, "spp": spp, "noise_threshold": threshold, "seconds": seconds,
           "cpu_seconds": cpu_seconds, "paths": paths,
           "relmse_mitsuba_ref": anchors.relative_mse(image, refs["mitsuba"]),
           "relmse_troupe_ref": anchors.relative_mse(image, refs["troupe"]) if "troupe" in refs else "",
           "mean_r": mean[0], "mean_g": mean[1], "mean_b": mean[2], "load_average": os.getloadavg()[0],
           "date": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")}
    detail = f"{spp} spp" if spp != "" else f"threshold {threshold}"
    IMAGE_CACHE.mkdir(exist_ok=True)
    np.save(_cached(row), image)
    against_troupe = f", {row['relmse_troupe_ref']:.3e} (Troupe's)" if "troupe" in refs else ""
    print(f"{LABELS[renderer]}, {detail}: {seconds:.2f} s wall, {cpu_seconds:.2f} s CPU, relMSE "
          f"{row['relmse_mitsuba_ref']:.3e} (Mitsuba's reference){against_troupe}", file=sys.stderr, flush=True)
    return row


def _cached(row: dict) -> Path:
    return IMAGE_CACHE / f"{row['renderer']}-{row['spp']}-{row['noise_threshold']}.npy"


def score_against_troupe_reference(rows: list[dict]) -> None:
    """Fill in the relMSE against the Troupe reference of rows measured before it existed (from IMAGE_CACHE)."""
    path = troupe_reference_path()
    if path is None:
        return
    reference = anchors.read_exr(path)
    for row in rows:
        if row["relmse_troupe_ref"] == "" and _cached(row).exists():
            row["relmse_troupe_ref"] = anchors.relative_mse(np.load(_cached(row)), reference)


# --- the renderers -------------------------------------------------------------------------------------------------

def anchor_series(renderer: str, spps: list[int], args, refs: dict) -> list[dict]:
    rows = []
    for spp in spps:
        with tempfile.TemporaryDirectory() as folder:
            out, exr = Path(folder) / "result.json", Path(folder) / "image.exr"
            command = [sys.executable, str(BENCHMARKS / "anchors.py"), renderer, "--spp", str(spp), "--max-depth",
                       str(args.max_depth), "--resolution", "256", "--seed", str(args.seed), "--json", str(out),
                       "--exr", str(exr)]
            done = subprocess.run(command, capture_output=True, text=True)
            if done.returncode != 0:
                raise RuntimeError(f"{renderer} failed:\n{done.stderr[-3000:]}")
            result = json.loads(out.read_text())
            rows.append(_row(renderer, anchors.read_exr(exr), result["seconds"], result["cpu_seconds"],
                             result["paths"], refs, spp=spp))
    return rows


def _engine_cpu(engine) -> float:
    return sum(speed._process_cpu_seconds(pid) for pid in engine.pids) + time.process_time()


def troupe_series(renderer: str, actors: int, scene, args, refs: dict) -> list[dict]:
    """Uniform renders, or adaptive ones for a renderer named *-adaptive, on one warm engine."""
    from troupe.backend.frame.adaptive import render_adaptive
    from troupe.backend.engines.local import LocalEngine
    from troupe.backend.render.work import RenderSettings

    rows = []
    with LocalEngine(actors=actors) as engine:
        engine.render(scene, RenderSettings(256, 256, 1, args.max_depth, args.seed))  # start, place, build BVHs
        if renderer.endswith("adaptive"):
            settings = RenderSettings(256, 256, args.adaptive_cap, args.max_depth, args.seed)
            for threshold in args.thresholds:
                cpu, t0 = _engine_cpu(engine), time.perf_counter()
                result = render_adaptive(engine, scene, settings, threshold, args.min_spp).adaptive
                seconds, cpu = time.perf_counter() - t0, _engine_cpu(engine) - cpu
                rows.append(_row(renderer, result.image, seconds, cpu, result.paths, refs, threshold=threshold))
        else:
            sampler = "independent" if renderer.endswith("independent") else "sobol"
            for spp in args.spp:
                settings = RenderSettings(256, 256, spp, args.max_depth, args.seed, sampler)
                cpu, t0 = _engine_cpu(engine), time.perf_counter()
                result = engine.render(scene, settings)
                seconds, cpu = time.perf_counter() - t0, _engine_cpu(engine) - cpu
                rows.append(_row(renderer, result.image, seconds, cpu, result.paths, refs, spp=spp))
    return rows


def tracer_series(renderer: str, scene, args, refs: dict) -> list[dict]:
    """The tracer alone in this process, rounds traced one unit after another; uniform is threshold 0, which is
    bitwise the uniform render (tests/test_adaptive.py)."""
    from troupe.backend.frame.adaptive import trace_adaptive
    from troupe.backend.render.tracer import PathTracer
    from troupe.backend.render.work import RenderSettings

    rows = []
    runs = [(t, args.adaptive_cap) for t in args.thresholds] if renderer.endswith("adaptive") else \
        [(0.0, spp) for spp in args.spp]
    for threshold, spp in runs:
        settings = RenderSettings(256, 256, spp, args.max_depth, args.seed)
        tracer = PathTracer(scene, settings)
        with anchors.Stopwatch() as watch:
            result = trace_adaptive(tracer, settings, threshold, args.min_spp)
        rows.append(_row(renderer, result.image, watch.seconds, watch.cpu_seconds, result.paths, refs,
                         **({"threshold": threshold} if threshold else {"spp": spp})))
    return rows


# --- the paper's scenes: adaptive against uniform ----------------------------------------------------------------

PAPER_CSV = RESULTS / "error_vs_time-paper.csv"
PAPER_CHART = RESULTS / "error_vs_time-paper.png"
PAPER_RESOLUTION = (128, 96)
PAPER_SPP, PAPER_THRESHOLDS, PAPER_REFERENCE_SPP = [8, 32, 128, 512], [0.25, 0.15, 0.1, 0.06, 0.035], 1024
PAPER_TARGETS = (1e-2, 3e-3)


def paper_reference(name: str, scene, max_depth: int) -> np.ndarray:
    """The scene's Troupe reference at PAPER_RESOLUTION (rendered with one actor per core once, then read)."""
    from troupe.backend.engines.local import LocalEngine
    from troupe.backend.render.work import RenderSettings

    from troupe.backend.frame.payloads import scene_digest

    w, h = PAPER_RESOLUTION
    digest = scene_digest(*scene.to_arrays())[:12]  # a regenerated scene gets a reference of its own
    path = RESULTS / f"{name}-{digest}-troupe-{PAPER_REFERENCE_SPP}spp-{w}x{h}.exr"
    if not path.exists():
        with LocalEngine() as engine:
            result = engine.render(scene, RenderSettings(w, h, PAPER_REFERENCE_SPP, max_depth, REFERENCE_SEED))
        anchors.write_exr(path, result.image)
        print(f"wrote {path} ({result.seconds:.0f} s)", file=sys.stderr, flush=True)
    return anchors.read_exr(path)


def paper_series(names: list[str], args) -> list[dict]:
    """On each paper scene: Troupe's tracer alone, uniform and adaptive, and Mitsuba 3 and Cycles at the same
    spp (each in a process of its own, as benchmarks/scene_anchors.py renders them), all against the scene's
    Troupe reference."""
    import scene_anchors
    from troupe.backend.frame.adaptive import trace_adaptive
    from troupe.backend.render.tracer import PathTracer
    from troupe.backend.scene.usd_loader import load_usd
    from troupe.backend.render.work import RenderSettings
    from troupe.scenes.catalog import scene_path

    rows, (w, h) = [], PAPER_RESOLUTION
    for name in names:
        scene = load_usd(scene_path(name))
        reference = paper_reference(name, scene, args.max_depth)

        def add(renderer, spp, threshold, seconds, cpu_seconds, paths, image):
            error = anchors.relative_mse(image, reference)
            rows.append({"scene": name, "renderer": renderer, "spp": spp if not threshold else "",
                         "noise_threshold": threshold or "", "seconds": seconds, "cpu_seconds": cpu_seconds,
                         "paths": paths, "relmse_troupe_ref": error, "load_average": os.getloadavg()[0],
                         "date": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M")})
            print(f"{name}, {LABELS[renderer]}, {spp if not threshold else threshold}: {cpu_seconds:.2f} s "
                  f"CPU, relMSE {error:.3e}", file=sys.stderr, flush=True)

        runs = [("tracer", 0.0, spp) for spp in PAPER_SPP] + \
            [("tracer-adaptive", t, ADAPTIVE_CAP) for t in PAPER_THRESHOLDS]
        for renderer, threshold, spp in runs:
            settings = RenderSettings(w, h, spp, args.max_depth, args.seed)
            tracer = PathTracer(scene, settings)
            with anchors.Stopwatch() as watch:
                result = trace_adaptive(tracer, settings, threshold, args.min_spp)
            add(renderer, spp, threshold, watch.seconds, watch.cpu_seconds, result.paths, result.image)
        with tempfile.TemporaryDirectory() as folder:
            arrays = scene_anchors.save_arrays(scene, Path(folder) / f"{name}.npz")
            for renderer in ("mitsuba", "cycles"):
                for result in scene_anchors.run_worker(renderer, arrays, w, h, PAPER_SPP, args.max_depth, args.seed,
                                                       None):
                    add(renderer, result["spp"], 0.0, result["seconds"], result["cpu_seconds"], result["paths"],
                        result["image"])
    return rows


def paper_chart(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(dict.fromkeys(r["scene"] for r in rows))
    figure, axes = plt.subplots(1, len(names), figsize=(5 * len(names), 4.6), squeeze=False)
    for ax, name in zip(axes[0], names):
        for renderer in ("tracer", "tracer-adaptive", "mitsuba", "cycles"):
            points = sorted((float(r["cpu_seconds"]), float(r["relmse_troupe_ref"])) for r in rows
                            if r["scene"] == name and r["renderer"] == renderer)
            if points:
                ax.loglog(*zip(*points), "--" if renderer.endswith("adaptive") else "-", marker="o", markersize=4,
                          label=LABELS[renderer])
        for target in PAPER_TARGETS:
            ax.axhline(target, color="grey", linewidth=0.6, linestyle=":")
        ax.set_title(f"{name}, {PAPER_RESOLUTION[0]}×{PAPER_RESOLUTION[1]}")
        ax.set_xlabel("CPU seconds")
        ax.grid(True, which="both", linewidth=0.3)
    axes[0][0].set_ylabel(f"relative MSE against Troupe's {PAPER_REFERENCE_SPP}-spp reference")
    axes[0][0].legend(fontsize=8)
    figure.tight_layout()
    figure.savefig(path, dpi=110)


def paper_table(rows: list[dict]) -> str:
    lines = ["| scene | renderer | CPU s to 1e-2 | CPU s to 3e-3 | load (1 min) |", "|---|---|---:|---:|---:|"]
    for name in dict.fromkeys(r["scene"] for r in rows):
        for renderer in ("tracer", "tracer-adaptive", "mitsuba", "cycles"):
            series = [r for r in rows if r["scene"] == name and r["renderer"] == renderer]
            if not series:
                continue
            loads = [float(r["load_average"]) for r in series]
            lines.append(f"| {name} | {LABELS[renderer]} | " + " | ".join(
                time_to(series, t, "cpu_seconds", "relmse_troupe_ref") for t in PAPER_TARGETS)
                + f" | {min(loads):.1f}–{max(loads):.1f} |")
    return "\n".join(lines)


# --- the report ----------------------------------------------------------------------------------------------------

def time_to(rows: list[dict], target: float, key: str = "seconds", error: str = "relmse_mitsuba_ref") -> str:
    """The time at which a renderer's error first falls to `target`, log-log interpolated between the last point
    above it and the first at or below it, on the points ordered by time."""
    points = sorted((float(r[key]), float(r[error])) for r in rows if r[error] != "")
    if not points:
        return "—"
    for i, (t, e) in enumerate(points):
        if e <= target:
            if i == 0:
                return f"≤ {t:.2f} (first point)"
            (t0, e0), (t1, e1) = points[i - 1], (t, e)
            if e0 == e1:
                return f"{t1:.2f}"
            f = (math.log(target) - math.log(e0)) / (math.log(e1) - math.log(e0))
            return f"{math.exp(math.log(t0) + f * (math.log(t1) - math.log(t0))):.2f}"
    best_t, best_e = min(points, key=lambda p: p[1])
    return f"not reached (best {best_e:.1e} at {best_t:.1f})"


def table(rows: list[dict]) -> str:
    by = {name: [r for r in rows if r["renderer"] == name] for name in RENDERERS}
    lines = ["| renderer | wall s to 1e-2 | wall s to 1e-3 | CPU s to 1e-2 | CPU s to 1e-3 | "
             "wall s to 1e-3, Troupe's reference | load (1 min) |", "|---|---:|---:|---:|---:|---:|---:|"]
    for name, series in by.items():
        if not series:
            continue
        loads = [float(r["load_average"]) for r in series]
        lines.append(f"| {LABELS[name]} | {time_to(series, 1e-2)} | {time_to(series, 1e-3)} | "
                     f"{time_to(series, 1e-2, 'cpu_seconds')} | {time_to(series, 1e-3, 'cpu_seconds')} | "
                     f"{time_to(series, 1e-3, error='relmse_troupe_ref')} | {min(loads):.1f}–{max(loads):.1f} |")
    return "\n".join(lines)


def reference_check(rows: list[dict]) -> str:
    """Per-channel means of the Troupe reference against Mitsuba's reference and each anchor's highest-spp render."""
    path = troupe_reference_path()
    if path is None:
        return "no Troupe reference yet (--make-reference N)"
    troupe = anchors.channel_means(anchors.read_exr(path))
    against = {"Mitsuba 3, 16384 spp (../shared/refs)": anchors.channel_means(
        anchors.read_exr(anchors.MITSUBA_REFERENCE))}
    for name in ("mitsuba", "cycles"):
        series = [r for r in rows if r["renderer"] == name and r["spp"] != ""]
        if series:
            top = max(series, key=lambda r: int(r["spp"]))
            against[f"{LABELS[name]}, {top['spp']} spp"] = [float(top[f"mean_{c}"]) for c in "rgb"]
    lines = [f"Troupe reference {path.name}: mean R, G, B = {', '.join(f'{v:.6f}' for v in troupe)}",
             "", "| Troupe reference against | R | G | B |", "|---|---:|---:|---:|"]
    for name, mean in against.items():
        lines.append(f"| {name} | " + " | ".join(f"{(a / b - 1) * 100:+.3f} %" for a, b in zip(troupe, mean)) + " |")
    return "\n".join(lines)


def chart(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, 2, figsize=(12, 4.8), sharey=True)
    for ax, key, title in ((axes[0], "seconds", "wall seconds"), (axes[1], "cpu_seconds", "CPU seconds")):
        for name in RENDERERS:
            points = sorted((float(r[key]), float(r["relmse_mitsuba_ref"])) for r in rows if r["renderer"] == name)
            if points:
                style = "--" if name.endswith("adaptive") else ":" if name.endswith("independent") else "-"
                ax.loglog(*zip(*points), style, marker="o", markersize=4, label=LABELS[name])
        for target in TARGETS:
            ax.axhline(target, color="grey", linewidth=0.6, linestyle=":")
        ax.set_xlabel(title)
        ax.grid(True, which="both", linewidth=0.3)
    axes[0].set_ylabel("relative MSE against Mitsuba's 16384-spp reference")
    axes[1].legend(fontsize=8)
    figure.suptitle("Cornell box, 256², max depth 6: error against time")
    figure.tight_layout()
    figure.savefig(path, dpi=110)


def read_rows(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def write_rows(path: Path, rows: list[dict], fields: list[str] = FIELDS) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--only", nargs="+", choices=RENDERERS, default=None, help="renderers to run (default all)")
    parser.add_argument("--report-only", action="store_true", help="run nothing: table and chart from the CSV")
    parser.add_argument("--spp", type=int, nargs="+", default=UNIFORM, help=f"Troupe's series (default {UNIFORM})")
    parser.add_argument("--anchor-spp", type=int, nargs="+", default=ANCHOR_SPP,
                        help=f"Mitsuba's and Cycles' series (default {ANCHOR_SPP})")
    parser.add_argument("--thresholds", type=float, nargs="+", default=THRESHOLDS,
                        help=f"adaptive Troupe's noise thresholds (default {THRESHOLDS})")
    parser.add_argument("--adaptive-cap", type=int, default=ADAPTIVE_CAP, help="adaptive: most spp of a pixel")
    parser.add_argument("--min-spp", type=int, default=ADAPTIVE_MIN_SPP, help="adaptive: samples of round 0")
    parser.add_argument("--max-depth", type=int, default=6)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--csv", type=Path, default=CSV_PATH, help=f"the rows (default {CSV_PATH.relative_to(REPO)})")
    parser.add_argument("--paper-scenes", nargs="+", metavar="NAME",
                        help="instead: adaptive against uniform on these scenes (office soda conference) at "
                             f"{PAPER_RESOLUTION[0]}x{PAPER_RESOLUTION[1]}, the tracer alone, against a "
                             f"{PAPER_REFERENCE_SPP}-spp Troupe reference of each")
    parser.add_argument("--make-reference", type=int, metavar="SPP", help="render the Troupe reference first")
    args = parser.parse_args(argv)
    if args.seed == REFERENCE_SEED:
        parser.error(f"seed {REFERENCE_SEED} is the Troupe reference's")

    if args.paper_scenes:
        rows = paper_series(args.paper_scenes, args)
        write_rows(PAPER_CSV, rows, list(rows[0]))
        paper_chart(rows, PAPER_CHART)
        print(paper_table(rows))
        return 0
    if args.make_reference:
        make_troupe_reference(args.make_reference, args.max_depth)
    if not args.report_only:
        from troupe.backend.scene.usd_loader import load_usd

        scene = load_usd(speed.CORNELL_USD)
        refs = references()
        cores = speed.machine()["cores"]
        for name in args.only or RENDERERS:
            if name in ("mitsuba", "cycles"):
                new = anchor_series(name, args.anchor_spp, args, refs)
            elif name.startswith("troupe"):
                new = troupe_series(name, 1 if name.startswith("troupe-1") else cores, scene, args, refs)
            else:
                new = tracer_series(name, scene, args, refs)
            # Written after each renderer, so an interrupted run keeps what it measured; re-read, so that rows
            # another run wrote meanwhile stay.
            write_rows(args.csv, [r for r in read_rows(args.csv) if r["renderer"] != name] + new)
    rows = read_rows(args.csv)
    score_against_troupe_reference(rows)
    write_rows(args.csv, rows)
    chart(rows, CHART_PATH)
    info = speed.machine()
    command = " ".join(shlex.quote(a) for a in [Path(sys.executable).name, *sys.argv])
    print(f"Command: `{command}`\nMachine: {info['cpu']}, {info['cores']} cores; 1-minute load average now "
          f"{info['load_average'][0]:.2f} (each row's is in the CSV)\n\n{table(rows)}\n\n{reference_check(rows)}\n"
          f"\nRows: {args.csv}; chart: {CHART_PATH}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
