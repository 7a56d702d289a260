"""Parallel efficiency at scale: the simulated engine, calibrated and validated on this machine.

    .venv/bin/python benchmarks/scale.py --scene office --actors 1 2 4 ... 1024 --spp 1024 --json OUT.json
        [--resolution 640x480] [--latency-us 50] [--bandwidth-gbps 10] [--straggler 4 [--straggler-at 0.5]]
        [--no-steal]
        [--topology auto|ring|torus|N] [--hops 3] [--tile 32] [--samples-per-unit 16]
        [--scene-distribution master|tree] [--no-spread] [--calibration FILE] [--no-ray-validation] [--validated]
        [--owners 1 2 4]
    .venv/bin/python benchmarks/scale.py --plot OUT.png --from A.json B.json ... [--stealing-only]

1. Calibration, on this machine: the scene (by name, `troupe.scenes.catalog.scene_path`) is rendered on the local
   engine with one actor at the study's resolution and --calibration-spp samples (default 16: one unit per tile),
   and every unit's trace time is recorded; a unit of the study costs its pixels' recorded cost per sample times
   its samples (linear in samples), plus a fixed cost per unit measured from units traced at 4 and 16 samples.
   The master's and an actor's CPU per message are measured on one core by running the real classes in this
   process (`simulated_calibration.measure_message_costs`), plus the local engine's queues' and pipes' CPU per
   message at each end (`measure_local_transport`); the scene's wire size, load and BVH build are timed.
   `--calibration FILE` keeps all this in FILE and reuses it when FILE exists, together with its validation.
2. Validation: real renders at --validation-spp on the local engine and on a Ray engine (a local Ray started here)
   with 1 and 2 actors, against the simulated engine with the calibration's costs and the same settings (and with
   each run's own unit costs: the model without the run-to-run drift of the machine); units of
   --validation-big-units samples on the local engine (the calibration scaled by samples); and the master's
   saturation: the local engine with tracers that return zero tiles at once, against the simulation. Every run's
   JSON holds the validation of the calibration it used: run here, or, with --validated, the one kept in the
   --calibration FILE when that calibration was validated (its rows name when they were measured).
3. The study: the simulated engine at each --actors count, with and without stealing (only without: --no-steal),
   on a network of --latency-us and --bandwidth-gbps links; --straggler F makes one actor F times slower (the
   middle one, or one run for each place in --straggler-at, fractions of r). T is the frame time, from the first
   RAY to the complete image; S = T_1 / T_r and e = S / r, with T_1 the simulation of one actor at full speed;
   scene set-up (distribution, loading, BVH) is reported apart. `--owners K ...` runs the study once for each
   number of rasterizer owners (1: the master sums the tiles, as before issue 24), T_1 staying one actor with the
   master; each row names its owners and the busiest owner's CPU share of T.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from troupe.backend.engines.engine import DEFAULT_TRACER, load_object
from troupe.backend.engines.local import LocalEngine
from troupe.backend.engines.simulated import LOSSES, SimulatedEngine
from troupe.backend.engines.simulated_calibration import (describe, measure_local_transport,
                                                          measure_message_costs, measure_setup,
                                                          measure_unit_overhead, record_units)
from troupe.backend.engines.simulated_costs import Calibration
from troupe.backend.engines.simulated_events import Network
from troupe.backend.engines.simulated_tracer import tile_key
from troupe.backend.frame.master import SAMPLES_PER_UNIT, TILE_SIZE, plan_frame
from troupe.backend.frame.payloads import tile_to_wire
from troupe.backend.render.work import RenderSettings, TileResult, WorkUnit
from troupe.backend.scene.usd_loader import load_usd
from troupe.protocol import Message, MessageType, encode
from troupe.scenes.catalog import scene_path

ZERO_TRACER = "troupe.backend.engines.simulated_tracer:ZeroTileTracer"
LOCAL_NETWORK = Network.of(40.0, 16.0)  # a local engine's queues and pipes: tens of µs, GB/s


# --- calibration ---
def calibrate(scene, name: str, width: int, height: int, spp: int, tracer: str, repeats: int) -> Calibration:
    settings = RenderSettings(width, height, spp=spp)
    factory = load_object(tracer)
    print(f"calibrating {name} at {width}×{height}, {spp} spp (units of {TILE_SIZE}² × {spp} samples), 1 actor, "
          f"the median of {repeats} renders per unit ...", flush=True)
    runs, load = [], os.getloadavg()[0]
    with LocalEngine(actors=1, tracer=tracer) as engine:
        engine.render(scene, RenderSettings(width, height, spp=1), samples_per_unit=1)  # warm: scene, BVH, caches
        for _ in range(repeats):
            result, records, _ = record_units(engine, scene, settings, samples_per_unit=spp)
            runs.append({tile_key(u): (u, s) for u, s in records})
    records = [(u, statistics.median(run[key][1] for run in runs)) for key, (u, _) in runs[0].items()]
    overhead = measure_unit_overhead(factory(scene, settings), settings)
    setup = measure_setup(scene, settings, factory)
    master, actor = measure_message_costs()
    transport = measure_local_transport()
    notes = {"scene": name, "tracer": tracer, "calibration_spp": spp, "repeats": repeats,
             "linear_in_samples_error": {"samples": overhead.check, "error": overhead.error},
             "handlers_master": master.to_json(), "handlers_actor": actor.to_json(),
             "transport": transport.to_json(), "measured": time.strftime("%Y-%m-%d %H:%M"),
             "load_average": [load, os.getloadavg()[0]]}
    return Calibration(records, width, height, overhead.fixed,
                       master.with_transport(transport.master_send, transport.master_receive),
                       actor.with_transport(transport.actor_send, transport.actor_receive), setup, notes)


def load_or_calibrate(path: Path | None, scene, args) -> Calibration:
    if path is not None and path.exists():
        calibration = Calibration.from_json(json.loads(path.read_text()))
        if (calibration.width, calibration.height) != (args.width, args.height):
            raise SystemExit(f"{path} was calibrated at {calibration.width}×{calibration.height}, not "
                             f"{args.width}×{args.height}")
        print(f"calibration from {path} ({calibration.notes.get('measured')})")
        return calibration
    calibration = calibrate(scene, args.scene, args.width, args.height, args.calibration_spp, args.tracer,
                            args.repeats)
    if path is not None:
        path.write_text(json.dumps(calibration.to_json()))
    return calibration


def kept_validation(path: Path | None) -> list[dict]:
    """The validation rows kept with a calibration file (--validated); a clear error where there are none."""
    kept = json.loads(path.read_text()).get("validation") if path is not None and path.exists() else None
    if not kept:
        raise SystemExit(f"--validated needs a --calibration FILE that was validated; {path} holds no validation")
    print(f"validation kept with {path}: {len(kept)} rows, measured {kept[0].get('measured', '?')}")
    return kept


def keep_validation(path: Path | None, validation: list[dict]) -> None:
    """Keep the rows with the calibration they validate, so that later runs of it carry them."""
    if path is None:
        return
    measured = time.strftime("%Y-%m-%d %H:%M")
    for row in validation:
        row.setdefault("measured", measured)
    calibration = json.loads(path.read_text())
    calibration["validation"] = validation
    path.write_text(json.dumps(calibration))


def tile_bytes(side: int) -> int:
    """The wire size of a TILE of side × side pixels without the denoising features."""
    zero = np.zeros((side, side, 3), np.float32)
    tile = TileResult(WorkUnit(0, 0, 0, 0, side, side, 0, SAMPLES_PER_UNIT), zero, zero)
    return len(encode(Message(MessageType.TILE, "actor-0", tile_to_wire(tile))))


def print_calibration(calibration: Calibration, spp: int) -> None:
    costs = calibration.unit_costs()
    units = plan_frame(RenderSettings(calibration.width, calibration.height, spp=spp), 0)
    frame = sum(costs.seconds(u) for u in units)
    mean_unit = frame / len(units)
    tile = calibration.master.receive_seconds(MessageType.TILE, tile_bytes(TILE_SIZE))
    print(f"\nUnit costs: measured per unit at {calibration.notes.get('calibration_spp')} spp and scaled linearly by "
          f"samples to {spp} spp; a {TILE_SIZE}²×{SAMPLES_PER_UNIT} unit costs {mean_unit * 1e3:.1f} ms on average, "
          f"of which {costs.per_unit * 1e3:.2f} ms fixed per unit. One actor traces {spp} spp in {frame:.1f} s.")
    check = calibration.notes.get("linear_in_samples_error")
    if check:
        print(f"The line through units of 4 and 16 samples predicts a unit of {check['samples']} samples within "
              f"{check['error']:+.1%} (median over 6 tiles).")
    print(f"Master, one core: a {tile_bytes(TILE_SIZE) / 1e3:.1f} KB TILE costs {tile * 1e6:.0f} µs with the "
          f"transport (at most {1 / tile:,.0f} tiles/s); {describe(calibration.master)}")
    print(f"Rendering actor: {describe(calibration.actor)}")
    s = calibration.setup
    print(f"Set-up per actor: scene {s.scene_bytes / 1e6:.2f} MB on the wire, load {s.load_seconds * 1e3:.1f} ms, "
          f"BVH {s.bvh_seconds * 1e3:.1f} ms")
    for r in (64, 256, 1024):
        rate = r / mean_unit
        print(f"  {r} actors send {rate:,.0f} tiles/s: the master is {rate * tile:.0%} busy")


# --- validation ---
def simulate(calibration: Calibration, actors: int, scene, settings: RenderSettings, network: Network, **options):
    engine_options = {k: options.pop(k) for k in ("topology", "hops", "speeds", "scene_distribution", "spread",
                                                  "recorded", "owners") if k in options}
    with SimulatedEngine(actors, calibration, network=network, **engine_options) as engine:
        return engine.render(scene, settings, **options)


def validate(calibration: Calibration, scene, args) -> list[dict]:
    rows = []
    cases = [("local", args.validation_spp, SAMPLES_PER_UNIT)]
    if not args.no_ray_validation:
        cases.append(("ray", args.validation_spp, SAMPLES_PER_UNIT))
    if args.validation_big_units:  # units larger than the calibration's: its costs scaled linearly by samples
        cases.append(("local", args.validation_big_units, args.validation_big_units))
    for kind, spp, samples_per_unit in cases:
        settings = RenderSettings(args.width, args.height, spp=spp)
        network = ray_network() if kind == "ray" else LOCAL_NETWORK
        for actors in (1, 2):
            load = os.getloadavg()[0]
            with make_engine(kind, actors, args.tracer) as engine:
                engine.render(scene, RenderSettings(args.width, args.height, spp=1), samples_per_unit=1)
                runs = [record_units(engine, scene, settings, samples_per_unit=samples_per_unit)
                        for _ in range(args.repeats)]
            measured, records, tiles = min(runs, key=lambda run: run[0].trace_seconds)
            own = Calibration(records, args.width, args.height, calibration.per_unit, calibration.master,
                              calibration.actor, calibration.setup)
            options = {"samples_per_unit": samples_per_unit}
            predicted = simulate(calibration, actors, scene, settings, network, **options)
            # With the run's own costs and tiles, the simulated frame is that run replayed: its image too.
            replayed = simulate(own, actors, scene, settings, network, recorded=tiles, **options)
            rows.append({"actors": actors, "engine": kind, "measured_s": measured.trace_seconds,
                         "simulated_s": predicted.trace_seconds,
                         "simulated_with_own_unit_costs_s": replayed.trace_seconds,
                         "image_identical": bool(np.array_equal(replayed.image, measured.image)),
                         "case": f"{spp} spp, units of {samples_per_unit} samples, fastest of {args.repeats}",
                         "load_average": [load, os.getloadavg()[0]]})
            print_validation(rows[-1])
    rows.append(validate_saturation(calibration, scene, args))
    if not args.no_ray_validation:
        import ray

        ray.shutdown()
    return rows


def validate_saturation(calibration: Calibration, scene, args) -> dict:
    """One actor whose units cost nothing: the frame time is the master's and the actor's message costs. At least
    1200 units, so that the frame is more than its start and its end."""
    rects = -(-args.width // TILE_SIZE) * -(-args.height // TILE_SIZE)
    settings = RenderSettings(args.width, args.height, spp=SAMPLES_PER_UNIT * max(1, -(-1200 // rects)))
    with LocalEngine(actors=1, tracer=ZERO_TRACER) as engine:
        engine.render(scene, settings)
        measured = min((engine.render(scene, settings) for _ in range(args.repeats)), key=lambda r: r.trace_seconds)
    free = Calibration([(u, 0.0) for u, _ in calibration.records], args.width, args.height, 0.0,
                       calibration.master, calibration.actor, calibration.setup)
    simulated = simulate(free, 1, scene, settings, LOCAL_NETWORK)
    row = {"actors": 1, "engine": "local", "measured_s": measured.trace_seconds,
           "simulated_s": simulated.trace_seconds, "case": "zero-cost units: the master saturated",
           "master_busy_fraction": simulated.master_busy / simulated.trace_seconds}
    print_validation(row)
    return row


def print_validation(row: dict) -> None:
    ratio = row["simulated_s"] / row["measured_s"]
    own = row.get("simulated_with_own_unit_costs_s")
    extra = f", with that run's own unit costs {own:.3f} s ({own / row['measured_s'] - 1:+.1%})" if own else ""
    if "image_identical" in row:
        extra += f"; replayed image {'bitwise the measured one' if row['image_identical'] else 'DIFFERS'}"
    if "load_average" in row:
        extra += f"; load average {row['load_average'][0]:.1f} → {row['load_average'][1]:.1f}"
    print(f"  {row['engine']:5} {row['actors']} actor(s), {row['case']}: measured {row['measured_s']:.3f} s, "
          f"simulated {row['simulated_s']:.3f} s ({ratio - 1:+.1%}){extra}", flush=True)


def make_engine(kind: str, actors: int, tracer: str):
    if kind == "local":
        return LocalEngine(actors=actors, tracer=tracer)
    from troupe.backend.engines.ray import RayEngine

    env = {"env_vars": {"PYTHONPATH": os.environ["PYTHONPATH"]}} if os.environ.get("PYTHONPATH") else None
    return RayEngine(actors=actors, tracer=tracer, runtime_env=env)


def ray_network() -> Network:
    """A local Ray started here (not one that happens to run on this machine), and its call's latency: half the
    fastest round trip to an actor's control lane."""
    import ray

    from troupe.backend.engines.ray_hosting import ActorHost

    if not ray.is_initialized():
        ray.init(address="local", include_dashboard=False, logging_level="WARNING", log_to_driver=False)
    host = ActorHost.remote("probe", DEFAULT_TRACER)
    ray.get(host.versions.remote())
    trips = []
    for _ in range(50):
        t0 = time.perf_counter()
        ray.get(host.versions.remote())
        trips.append(time.perf_counter() - t0)
    ray.kill(host)
    latency = min(trips) / 2
    print(f"  Ray: a call's round trip {min(trips) * 1e3:.2f} ms; simulated with a latency of {latency * 1e6:.0f} µs")
    return Network(latency, LOCAL_NETWORK.bandwidth)


# --- the study ---
def study(calibration: Calibration, scene, args) -> list[dict]:
    settings = RenderSettings(args.width, args.height, spp=args.spp)
    network = Network.of(args.latency_us, args.bandwidth_gbps)
    options = {"tile": args.tile, "samples_per_unit": args.samples_per_unit, "topology": args.topology,
               "hops": args.hops, "scene_distribution": args.scene_distribution, "spread": args.spread}
    t1 = simulate(calibration, 1, scene, settings, network, steal=False, **options).trace_seconds
    rows = []
    steals = [False] if args.no_steal else [True, False]
    for owners, steal, actors in ((o, s, a) for o in args.owners for s in steals for a in args.actors):
        # Without a straggler, one run; with one, a run for each of its places (its cost depends on the
        # blocks it holds and on its neighbours').
        places = sorted({min(actors - 1, int(f * actors)) for f in args.straggler_at}) \
            if args.straggler and actors > 1 else [None]
        for place in places:
            speeds = {f"actor-{place}": 1.0 / args.straggler} if place is not None else None
            result = simulate(calibration, actors, scene, settings, network, steal=steal, speeds=speeds,
                              owners=owners, **options)
            t = result.trace_seconds
            rows.append({"actors": actors, "owners": owners, "steal": steal, "seconds": t, "speedup": t1 / t,
                         "efficiency": t1 / (actors * t), "setup_seconds": result.setup_seconds,
                         "master_busy": result.master_busy / t, "owner_busy": result.owner_busy / t,
                         "losses": result.losses})
            if place is not None:
                rows[-1]["straggler"] = f"actor-{place}"
            print(f"  r={actors:5d} owners={owners} steal={'on ' if steal else 'off'} T={t:9.3f} s  "
                  f"e={rows[-1]['efficiency']:.3f}{'' if place is None else f'  straggler actor-{place}'}  "
                  f"(simulated in {result.wall_seconds:.1f} s; the master charged {result.master_charged:.3f} "
                  f"s, its handlers took {result.master_real:.3f} s here)", flush=True)
    return rows


def print_tables(name: str, rows: list[dict], args) -> None:
    network = f"{args.latency_us:g} µs, {args.bandwidth_gbps:g} Gb/s"
    slower = f", one actor {args.straggler:g}× slower" if args.straggler else ""
    for owners, steal in ((o, s) for o in args.owners for s in (True, False)):
        chosen = [r for r in rows if r["steal"] == steal and r["owners"] == owners]
        if not chosen:
            continue
        print(f"\n{name}, {args.width}×{args.height}, {args.spp} spp, stealing {'on' if steal else 'off'}, "
              f"{network}{slower}; units {args.tile}²×{args.samples_per_unit}"
              f"{'' if args.spread else ', not spread'}; {owners} rasterizer owner(s)\n")
        print("| r | T (s) | S | e | set-up (s) | master busy | owner busy | " + " | ".join(LOSSES) + " |")
        print("|---:|---:|---:|---:|---:|---:|---:|" + "---:|" * len(LOSSES))
        for r in chosen:
            losses = " | ".join(f"{r['losses'][k]:.3f}" for k in LOSSES)
            straggler = f" ({r['straggler']})" if "straggler" in r else ""
            print(f"| {r['actors']}{straggler} | {r['seconds']:.3f} | {r['speedup']:.2f} | {r['efficiency']:.3f} | "
                  f"{r['setup_seconds']:.3f} | {r['master_busy']:.0%} | {r['owner_busy']:.0%} | {losses} |")


# --- the plot ---
def plot(out: Path, inputs: list[Path], stealing_only: bool = False) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = [json.loads(p.read_text()) for p in inputs]
    scenes = sorted({run["scene"] for run in runs}, key=[run["scene"] for run in runs].index)
    fig, axes = plt.subplots(1, len(scenes), figsize=(5 * len(scenes), 4), sharey=True, squeeze=False)
    for ax, scene in zip(axes[0], scenes):
        for colour, run in enumerate(r for r in runs if r["scene"] == scene):
            for steal in (True,) if stealing_only else (True, False):
                rows = sorted((r for r in run["rows"] if r["steal"] == steal and "straggler" not in r),
                              key=lambda r: r["actors"])
                if rows:
                    label = run.get("label") or f"{run['spp']} spp"
                    ax.plot([r["actors"] for r in rows], [r["efficiency"] for r in rows], color=f"C{colour}",
                            marker="o" if steal else "x", linestyle="-" if steal else "--",
                            label=label if steal else f"{label}, no stealing")
        ax.set_xscale("log", base=2)
        ax.set_ylim(0, 1.05)
        ax.axhline(0.95, color="grey", linewidth=0.5)
        ax.set_title(scene)
        ax.set_xlabel("actors r")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    axes[0][0].set_ylabel("efficiency e = T₁ / (r·T_r)")
    fig.tight_layout()
    fig.savefig(out, dpi=120)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scene", help="office, soda, conference, cornell or a USD file")
    parser.add_argument("--actors", type=int, nargs="+", default=[1, 2, 4, 8, 16, 32, 64, 128, 256, 512, 1024])
    parser.add_argument("--spp", type=int, default=1024)
    parser.add_argument("--resolution", default="640x480")
    parser.add_argument("--latency-us", type=float, default=50.0)
    parser.add_argument("--bandwidth-gbps", type=float, default=10.0)
    parser.add_argument("--straggler", type=float, default=None, help="one actor this many times slower")
    parser.add_argument("--straggler-at", type=float, nargs="+", default=[0.5],
                        help="where the straggler is, as fractions of r (one run for each)")
    parser.add_argument("--no-steal", action="store_true", help="only without stealing")
    parser.add_argument("--topology", default="auto", help="auto, ring, torus, or an even number of ring neighbours")
    parser.add_argument("--hops", type=int, default=3)
    parser.add_argument("--owners", type=int, nargs="+", default=[1],
                        help="rasterizer owners, one study for each count (1: the master sums the tiles)")
    parser.add_argument("--tile", type=int, default=TILE_SIZE)
    parser.add_argument("--samples-per-unit", type=int, default=SAMPLES_PER_UNIT)
    parser.add_argument("--scene-distribution", choices=("master", "tree"), default="master")
    parser.add_argument("--no-spread", dest="spread", action="store_false",
                        help="the master deals units in plan order (Master.start(spread=False)), not spread")
    parser.add_argument("--calibration-spp", type=int, default=SAMPLES_PER_UNIT)
    parser.add_argument("--validation-spp", type=int, default=SAMPLES_PER_UNIT)
    parser.add_argument("--validation-big-units", type=int, default=64,
                        help="also validate units of this many samples on the local engine (0: not)")
    parser.add_argument("--repeats", type=int, default=3, help="real renders per calibration and validation case")
    parser.add_argument("--calibration", type=Path, help="keep the calibration here; reuse it if it exists")
    parser.add_argument("--tracer", default=DEFAULT_TRACER)
    parser.add_argument("--no-ray-validation", action="store_true")
    parser.add_argument("--validated", action="store_true", help="use the validation kept with the --calibration "
                                                                  "FILE instead of validating again")
    parser.add_argument("--label", help="names this run in the plot's legend")
    parser.add_argument("--json", type=Path)
    parser.add_argument("--plot", type=Path, help="plot e against r from the --from JSON files")
    parser.add_argument("--from", dest="inputs", type=Path, nargs="+", default=[])
    parser.add_argument("--stealing-only", action="store_true", help="plot only the runs with stealing")
    args = parser.parse_args(argv)
    if args.plot:
        plot(args.plot, args.inputs, args.stealing_only)
        return 0
    if not args.scene:
        parser.error("--scene is required")
    args.width, args.height = (int(v) for v in args.resolution.lower().split("x"))
    if args.topology.isdigit():
        args.topology = int(args.topology)
    scene = load_usd(scene_path(args.scene))
    calibration = load_or_calibrate(args.calibration, scene, args)
    print_calibration(calibration, args.spp)
    validation = kept_validation(args.calibration) if args.validated else None
    if validation is None:
        print("\nValidation (trace seconds, first RAY to the complete image):")
        validation = validate(calibration, scene, args)
        keep_validation(args.calibration, validation)
    print("\nStudy:")
    rows = study(calibration, scene, args)
    print_tables(args.scene, rows, args)
    if args.json:
        args.json.write_text(json.dumps({
            "scene": args.scene, "resolution": [args.width, args.height], "spp": args.spp, "rows": rows,
            "validation": validation, "label": args.label,
            "network": {"latency_us": args.latency_us, "bandwidth_gbps": args.bandwidth_gbps},
            "straggler": args.straggler, "straggler_at": args.straggler_at, "topology": args.topology,
            "hops": args.hops, "owners": args.owners, "tile": args.tile,
            "samples_per_unit": args.samples_per_unit, "scene_distribution": args.scene_distribution,
            "spread": args.spread,
            "calibration": calibration.notes}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
