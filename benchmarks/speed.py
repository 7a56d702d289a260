"""Paths per second on the Cornell box: Troupe (1 actor … all cores), Mitsuba 3 (llvm_ad_rgb) and Cycles (CPU).

    .venv/bin/python benchmarks/speed.py [--spp 64] [--max-depth 6] [--resolution 256] [--repeats 1]

All renderers trace the same scene (Troupe: scenes/cornell.usda; the anchors: the Mitsuba XML it was converted
from, see anchors.py) at the same resolution, spp and max depth, one after another on this machine; each anchor
runs in a subprocess of its own (Mitsuba and bpy each bring an LLVM). A path is one camera sample, so paths per
second = width × height × spp / seconds. What each time covers:

- Mitsuba: `mi.render` to the image in memory, after a warm-up render (kernel compiled or cached).
- Cycles: `bpy.ops.render.render` (scene sync, BVH, tracing), after a warm-up render.
- Troupe: `LocalEngine.render` on warm workers (started, scene placed and BVH built by a 1-spp warm-up render):
  the SCENE handshake, the whole frame protocol and the rasterizer.

What a user waits for is measured too: the whole `troupe render cornell` process at --process-spp (1024 by
default) on all cores, start to exit, against the whole process of the Mitsuba anchor (`anchors.py mitsuba`: Python
start, import, scene load, a 1-spp warm-up, the render, the image written); and the tracer's kernels compiled cold
into an empty cache (`troupe warm`, what set-up pays once per host) and loaded warm from it.

With --repeats N each measurement is the fastest of N rounds (the cores may be shared). The report also gives the
parallel efficiency S_n / n = T_1 / (n T_n), and the actor runtime's overhead. The target is judged on the overhead
paired by unit (`run_paired_overhead`, --overhead-rounds): how much slower each work unit traces inside an actor
than in this process, with each unit's fastest of several rounds in each place, times the actor's own accounting of
the time it does not trace and the frame's handshake and barrier. Pairing unit by unit makes the machine's drift
cancel; on a shared VM the same render's time varies by 10 % and more from one run to the next, more than the 3 %
to be measured. The end-to-end figures are given too: the 1-actor render against the same units traced in this
process with no actors, in wall time and in CPU time (workers plus master).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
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
sys.path.insert(0, str(BENCHMARKS))
import anchors  # noqa: E402

CORNELL_USD = REPO / "scenes" / "cornell.usda"

TARGET_VS_CYCLES = 3.0  # Troupe ≥ 3× Cycles' paths per CPU-second, warm
TARGET_VS_MITSUBA = 0.6  # … and ≥ 0.6× Mitsuba 3's; the whole troupe render process ≥ 0.6× Mitsuba's whole process
TARGET_COLD_COMPILE = 10.0  # seconds, once per host
TARGET_EFFICIENCY_2 = 0.95  # S_2 / 2
TARGET_OVERHEAD = 0.03  # the actor runtime's own share of render time


# --- the machine -----------------------------------------------------------------------------------------------------

def machine() -> dict:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    memory = None
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal"):
                memory = int(line.split()[1]) * 1024
    except OSError:
        pass
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return {"cpu": cpu, "cores": usable, "logical_cpus": os.cpu_count(), "memory_bytes": memory,
            "load_average": list(os.getloadavg()), "python": platform.python_version(),
            "system": f"{platform.system()} {platform.release()}"}


# --- the renderers ---------------------------------------------------------------------------------------------------

def run_anchor(renderer: str, args, threads: int | None = None) -> dict:
    """One anchor render in a fresh process: its JSON result (seconds, paths, channel means)."""
    with tempfile.TemporaryDirectory() as folder:
        out = Path(folder) / "result.json"
        command = [sys.executable, str(BENCHMARKS / "anchors.py"), renderer, "--spp", str(args.spp),
                   "--max-depth", str(args.max_depth), "--resolution", str(args.resolution),
                   "--seed", str(args.seed), "--json", str(out)]
        if threads is not None:
            command += ["--threads", str(threads)]
        done = subprocess.run(command, capture_output=True, text=True)
        if done.returncode != 0:
            raise RuntimeError(f"{renderer} failed:\n{done.stderr[-3000:]}")
        return json.loads(out.read_text())


def _process_cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of a live process so far, from /proc."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def warmed_tracer(scene, settings):
    """A PathTracer of `settings` in this process, warmed up as the engine's workers are, by a 1-spp frame."""
    from dataclasses import replace

    from troupe.backend.frame.master import plan_frame
    from troupe.backend.render.tracer import PathTracer

    tracer = PathTracer(scene, settings)
    for unit in plan_frame(replace(settings, spp=1), frame=0):
        tracer.trace(unit)
    return tracer


def run_tracer_alone(scene, settings) -> dict:
    """The frame's work units traced one after another in this process, with no actors, queues or messages:
    the time to which the actor runtime adds nothing."""
    from troupe.backend.frame.master import plan_frame

    tracer = warmed_tracer(scene, settings)
    units = plan_frame(settings, frame=0)
    sums = np.zeros((settings.height, settings.width, 3), dtype=np.float64)
    with anchors.Stopwatch() as watch:
        for unit in units:
            tile = tracer.trace(unit)
            sums[unit.y0:unit.y1, unit.x0:unit.x1] += tile.sums
    paths = settings.width * settings.height * settings.spp
    return {"seconds": watch.seconds, "cpu_seconds": watch.cpu_seconds, "paths": paths,
            "paths_per_second": paths / watch.seconds, "mean": anchors.channel_means(sums / settings.spp)}


def run_troupe(scene, settings, actors: int) -> dict:
    """One render on a warm LocalEngine with `actors` workers. CPU seconds are the workers' and this process's
    (the master and rasterizer)."""
    from dataclasses import replace

    from troupe.backend.engines.local import LocalEngine
    from troupe.backend.frame.result import phase_totals

    with LocalEngine(actors=actors) as engine:
        engine.render(scene, replace(settings, spp=1))
        workers_before = sum(_process_cpu_seconds(pid) for pid in engine.pids)
        master_before = time.process_time()
        result = engine.render(scene, settings)
        master_cpu = time.process_time() - master_before
        workers_cpu = sum(_process_cpu_seconds(pid) for pid in engine.pids) - workers_before
    return {"actors": actors, "seconds": result.seconds, "cpu_seconds": master_cpu + workers_cpu,
            "master_cpu_seconds": master_cpu, "workers_cpu_seconds": workers_cpu,
            "trace_seconds": result.trace_seconds,
            "paths": result.paths, "paths_per_second": result.paths / result.seconds,
            "overhead": result.overhead, "phases": phase_totals(result.actor_stats),
            "mean": anchors.channel_means(result.image), "finite": bool(np.isfinite(result.image).all())}


def run_whole_process(command: list[str], env: dict | None = None) -> float:
    """Wall seconds of a command from its start to its exit."""
    start = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True, env=env)
    seconds = time.perf_counter() - start
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(command)} failed:\n{done.stderr[-3000:]}")
    return seconds


def run_processes(args) -> dict:
    """What a user waits for: the whole troupe render and Mitsuba processes, and the kernels' cold compile and warm
    load."""
    with tempfile.TemporaryDirectory() as folder:
        troupe = str(Path(sys.executable).with_name("troupe"))
        spp = str(args.process_spp)
        render = run_whole_process([troupe, "render", "cornell", "-o", str(Path(folder) / "cornell.exr"), "--spp",
                                    spp, "--resolution", f"{args.resolution}x{args.resolution}",
                                    "--max-depth", str(args.max_depth)])
        mitsuba = run_whole_process([sys.executable, str(BENCHMARKS / "anchors.py"), "mitsuba", "--spp", spp,
                                     "--max-depth", str(args.max_depth), "--resolution", str(args.resolution),
                                     "--exr", str(Path(folder) / "mitsuba.exr")])
        env = {**os.environ, "TROUPE_KERNEL_CACHE": str(Path(folder) / "kernels")}
        cold = run_whole_process([troupe, "warm"], env)
        warm = run_whole_process([troupe, "warm"], env)
    return {"spp": args.process_spp, "troupe_render_seconds": render, "mitsuba_process_seconds": mitsuba,
            "cold_compile_seconds": cold, "warm_load_seconds": warm}


def _cores() -> list[int]:
    return sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []


def _pin(pid: int, cores: set[int]) -> None:
    if cores and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(pid, cores)


def run_paired_overhead(scene, settings, rounds: int) -> dict:
    """The actor runtime's overhead, measured so that neither the machine's drift nor its cores' unequal speeds
    count. Each round renders the frame on one actor, freshly started and warmed up, and then traces the same
    units in this process, both on the same core, which changes from round to round (the master meanwhile on
    another; the cores of a VM need not be equally fast: the one that takes the devices' interrupts, say); each
    unit keeps its fastest trace time of all rounds in each place, so a burst of load from elsewhere lands on a few
    units of one round rather than on a unit's every round. The parts:

    - trace slowdown: Σ over units of the fastest trace time inside the actor / the same sum traced alone, − 1:
      what running inside an actor process (shared-memory scene, the runtime's allocations) costs the tracing
      itself, which the actor's own accounting cannot see;
    - not tracing: the actor's own accounting, 1 − trace time / the tracing phase's wall time, in the same window
      as the tracing, so drift cancels too: messages, decoding, waits for work and the barrier (median of rounds);
    - the frame's handshake and barrier: the render's time outside its tracing phase (median of rounds).
    """
    from dataclasses import replace

    from troupe.backend.engines.local import LocalEngine
    from troupe.backend.frame.master import plan_frame

    def key(unit):
        return unit.x0, unit.y0, unit.s0

    in_actor: dict[tuple, float] = {}
    alone: dict[tuple, float] = {}
    not_tracing, frame_fixed = [], []
    warm_up = replace(settings, spp=1)
    tracer = warmed_tracer(scene, settings)
    units = plan_frame(settings, frame=0)
    cores = _cores()

    def keep(tile, _rasterizer):
        k = key(tile.unit)
        in_actor[k] = min(in_actor.get(k, float("inf")), tile.seconds)

    try:
        for r in range(rounds):
            core = {cores[r % len(cores)]} if len(cores) > 1 else set()
            with LocalEngine(actors=1) as engine:
                engine.start()
                _pin(engine.pids[0], core)
                _pin(0, set(cores) - core)
                engine.render(scene, warm_up)
                result = engine.render(scene, settings, on_tile=keep)
            not_tracing.append(result.overhead)
            frame_fixed.append((result.seconds - result.trace_seconds) / result.seconds)
            _pin(0, core)
            for unit in units:
                k = key(unit)
                alone[k] = min(alone.get(k, float("inf")), tracer.trace(unit).seconds)
    finally:
        _pin(0, set(cores))
    slowdown = sum(in_actor.values()) / sum(alone[k] for k in in_actor) - 1.0
    accounted = float(np.median(not_tracing))
    fixed = float(np.median(frame_fixed))
    # Render time = trace time (alone) × (1 + slowdown) / (1 − not tracing) / (1 − frame's fixed costs).
    total = (1.0 + slowdown) / (1.0 - accounted) / (1.0 - fixed) - 1.0
    return {"rounds": rounds, "units": len(units), "slowdown": slowdown, "not_tracing": accounted,
            "frame_fixed": fixed, "total": total, "trace_alone_seconds": sum(alone.values()),
            "trace_in_actor_seconds": sum(in_actor.values()), "pinned": len(cores) > 1}


def _keep_fastest(best: dict, key: str, result: dict) -> None:
    if key not in best or result["seconds"] < best[key]["seconds"]:
        best[key] = result


# --- the report ------------------------------------------------------------------------------------------------------

def _verdict(ok: bool) -> str:
    return "met" if ok else "NOT met"


def report(results: dict) -> str:
    """The measurements as Markdown: renderers, scaling, targets."""
    m, settings = results["machine"], results["settings"]
    troupe, alone = results["troupe"], results["tracer_alone"]
    one, full = troupe[0], troupe[-1]
    mitsuba, cycles = results["mitsuba"], results["cycles"]
    reference = results.get("reference_mean")
    gib = m["memory_bytes"] / 2 ** 30 if m["memory_bytes"] else float("nan")
    lines = [
        f"- Command: `{results['command']}`",
        f"- Date: {results['date']}",
        f"- Machine: {m['cpu']}, {m['cores']} cores usable ({m['logical_cpus']} logical), {gib:.1f} GiB RAM, "
        f"{m['system']}, Python {m['python']}; 1-minute load average {m['load_average'][0]:.2f} at the start, "
        f"{results['load_average_end'][0]:.2f} at the end",
        f"- Scene: Cornell box, {settings['resolution']}², {settings['spp']} spp, max depth {settings['max_depth']}, "
        f"seed {settings['seed']}; fastest of {settings['repeats']} round(s)",
        "",
        "| renderer | threads | seconds | paths/s | CPU seconds | paths per CPU-second | mean R, G, B vs reference |",
        "|---|---:|---:|---:|---:|---:|---|",
    ]

    def vs_reference(mean):
        if reference is None:
            return "—"
        return ", ".join(f"{(a / b - 1) * 100:+.2f} %" for a, b in zip(mean, reference))

    rows = [(f"Troupe, {t['actors']} actor{'s' if t['actors'] > 1 else ''}", t["actors"], t) for t in troupe]
    rows += [("Troupe's tracer alone (no actors)", 1, alone), ("Mitsuba 3 llvm_ad_rgb", m["cores"], mitsuba),
             ("Cycles (CPU)", m["cores"], cycles)]
    for name, threads, r in rows:
        lines.append(f"| {name} | {threads} | {r['seconds']:.2f} | {r['paths'] / r['seconds'] / 1e6:.3f} M | "
                     f"{r['cpu_seconds']:.2f} | {r['paths'] / r['cpu_seconds'] / 1e6:.3f} M | "
                     f"{vs_reference(r['mean'])} |")

    lines += ["", "| actors n | T_n (s) | S_n = T_1/T_n | S_n/n | CPU beyond the tracer alone | CPU s: workers, "
              "master | not tracing, by the actors' own accounting | idle (Σ s) | transfer (Σ s) |",
              "|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for t in troupe:
        speedup = one["seconds"] / t["seconds"]
        extra_cpu = (t["cpu_seconds"] - alone["cpu_seconds"]) / t["cpu_seconds"]
        lines.append(f"| {t['actors']} | {t['seconds']:.2f} | {speedup:.2f} | {speedup / t['actors']:.3f} | "
                     f"{extra_cpu * 100:.1f} % | {t['workers_cpu_seconds']:.2f}, {t['master_cpu_seconds']:.2f} | "
                     f"{t['overhead'] * 100:.1f} % | {t['phases'].get('idle', 0):.2f} | "
                     f"{t['phases'].get('transfer', 0):.2f} |")

    wall_overhead = (one["seconds"] - alone["seconds"]) / one["seconds"]
    cpu_overhead = (one["cpu_seconds"] - alone["cpu_seconds"]) / one["cpu_seconds"]

    def per_cpu_second(r):
        return r["paths"] / r["cpu_seconds"]
    vs_cycles = per_cpu_second(full) / per_cpu_second(cycles)
    vs_mitsuba = per_cpu_second(full) / per_cpu_second(mitsuba)
    process = results["processes"]
    whole = process["mitsuba_process_seconds"] / process["troupe_render_seconds"]
    lines += ["", f"What a user waits for ({process['spp']} spp, all cores): the whole `troupe render` process "
              f"{process['troupe_render_seconds']:.2f} s, Mitsuba's whole process "
              f"{process['mitsuba_process_seconds']:.2f} s; the kernels compiled into an empty cache "
              f"{process['cold_compile_seconds']:.1f} s (once per host, at set-up), loaded from it "
              f"{process['warm_load_seconds']:.2f} s (both as whole `troupe warm` processes)."]
    lines += ["", "| target | measured | |", "|---|---:|---|",
              f"| Troupe, all {full['actors']} cores, ≥ {TARGET_VS_CYCLES:g}× Cycles' paths per CPU-second | "
              f"{vs_cycles:.2f}× | {_verdict(vs_cycles >= TARGET_VS_CYCLES)} |",
              f"| Troupe, all {full['actors']} cores, ≥ {TARGET_VS_MITSUBA:g}× Mitsuba 3's paths per CPU-second | "
              f"{vs_mitsuba:.2f}× | {_verdict(vs_mitsuba >= TARGET_VS_MITSUBA)} |",
              f"| the whole `troupe render` process ≥ {TARGET_VS_MITSUBA:g}× Mitsuba's whole process (speed) | "
              f"{whole:.2f}× | {_verdict(whole >= TARGET_VS_MITSUBA)} |",
              f"| a cold compile ≤ {TARGET_COLD_COMPILE:g} s | {process['cold_compile_seconds']:.1f} s | "
              f"{_verdict(process['cold_compile_seconds'] <= TARGET_COLD_COMPILE)} |"]
    two = next((t for t in troupe if t["actors"] == 2), None)
    if two is not None:
        efficiency = one["seconds"] / two["seconds"] / 2
        lines.append(f"| efficiency S_2/2 ≥ {TARGET_EFFICIENCY_2} | {efficiency:.3f} | "
                     f"{_verdict(efficiency >= TARGET_EFFICIENCY_2)} |")
    paired = results["paired_overhead"]
    lines.append(f"| actor runtime overhead ≤ {TARGET_OVERHEAD * 100:g} % of render time (1 actor, paired by unit "
                 f"over {paired['rounds']} rounds) | {paired['total'] * 100:.1f} % | "
                 f"{_verdict(paired['total'] <= TARGET_OVERHEAD)} |")
    pinned = "; actor and tracer alone on the same core, a different one each round" if paired["pinned"] else ""
    lines += ["", f"The overhead paired by unit ({paired['units']} units, each unit's fastest of {paired['rounds']} "
              f"rounds in each place{pinned}; see `run_paired_overhead`):", "",
              "| trace inside the actor against alone | not tracing, by the actor's accounting (median) | the frame's "
              "handshake and barrier, outside the tracing phase (median) | render time beyond the tracer alone |",
              "|---:|---:|---:|---:|",
              f"| {paired['slowdown'] * 100:+.1f} % ({paired['trace_in_actor_seconds']:.2f} s against "
              f"{paired['trace_alone_seconds']:.2f} s) | {paired['not_tracing'] * 100:.1f} % | "
              f"{paired['frame_fixed'] * 100:.1f} % | {paired['total'] * 100:.1f} % |", "",
              "The end-to-end comparison, 1 actor against the tracer alone, each the fastest of the rounds (on a "
              "shared machine its noise can exceed the target):", "",
              f"- wall time: {wall_overhead * 100:.1f} %; CPU time (workers and master): {cpu_overhead * 100:.1f} %"]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--spp", type=int, default=64)
    parser.add_argument("--max-depth", type=int, default=6)
    parser.add_argument("--resolution", type=int, default=256)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeats", type=int, default=1, help="rounds of all measurements; each reports its fastest")
    parser.add_argument("--actors", type=int, nargs="+", default=None,
                        help="Troupe actor counts (default: 1, 2 and all cores)")
    parser.add_argument("--overhead-rounds", type=int, default=5,
                        help="rounds of the overhead measurement paired by unit")
    parser.add_argument("--process-spp", type=int, default=1024,
                        help="spp of the whole-process comparison with Mitsuba (default 1024)")
    parser.add_argument("--json", type=Path, help="also write the measurements here")
    args = parser.parse_args(argv)
    if args.repeats < 1 or args.spp < 1 or args.overhead_rounds < 1:
        parser.error("--repeats, --spp and --overhead-rounds must be at least 1")

    from troupe.backend.scene.usd_loader import load_usd
    from troupe.backend.render.work import RenderSettings

    info = machine()
    counts = sorted(set(args.actors or [1, 2, info["cores"]]))
    if counts[0] != 1:
        counts.insert(0, 1)  # the speedup is measured against one actor
    scene = load_usd(CORNELL_USD)
    settings = RenderSettings(args.resolution, args.resolution, args.spp, args.max_depth, args.seed)

    results = {"command": " ".join(shlex.quote(a) for a in [Path(sys.executable).name, *sys.argv]),
               "date": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"), "machine": info,
               "settings": {"resolution": args.resolution, "spp": args.spp, "max_depth": args.max_depth,
                            "seed": args.seed, "repeats": args.repeats}}
    if anchors.MITSUBA_REFERENCE.exists() and args.resolution == 256 and args.max_depth == 6:
        results["reference_mean"] = anchors.channel_means(anchors.read_exr(anchors.MITSUBA_REFERENCE))

    # Round robin, so that a burst of load from elsewhere on the machine does not land on one renderer only.
    best = {}
    for repeat in range(args.repeats):
        print(f"round {repeat + 1}/{args.repeats}: Mitsuba 3, Cycles, Troupe tracer alone, Troupe with "
              f"{', '.join(map(str, counts))} actors", file=sys.stderr, flush=True)
        _keep_fastest(best, "mitsuba", run_anchor("mitsuba", args))
        _keep_fastest(best, "cycles", run_anchor("cycles", args))
        _keep_fastest(best, "tracer_alone", run_tracer_alone(scene, settings))
        for n in counts:
            _keep_fastest(best, f"troupe-{n}", run_troupe(scene, settings, n))
    results.update({key: best[key] for key in ("mitsuba", "cycles", "tracer_alone")})
    results["troupe"] = [best[f"troupe-{n}"] for n in counts]
    print(f"overhead paired by unit: {args.overhead_rounds} rounds", file=sys.stderr, flush=True)
    results["paired_overhead"] = run_paired_overhead(scene, settings, args.overhead_rounds)
    print(f"whole processes at {args.process_spp} spp; the kernels cold and warm", file=sys.stderr, flush=True)
    results["processes"] = run_processes(args)

    results["load_average_end"] = list(os.getloadavg())
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))
    print(report(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
