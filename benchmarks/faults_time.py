"""What lost, repeated, corrupted and late messages and killed actors cost a frame: the Cornell box at 128², 16 spp,
on 3 local actors, once clean and once under each TROUPE_FAULTS kind at the rates of tests/test_faults.py, each a
process of its own; the frame's wall time, the actors lost, the units re-issued, and whether the image is bitwise
the clean one.

    .venv/bin/python benchmarks/faults_time.py [--seed 3]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

KINDS = ("drop:0.03", "duplicate:0.1", "corrupt:0.03", "delay:0.1", "kill:0.04")  # tests/test_faults.py's rates
RENDER = """
import hashlib, json, time
import numpy as np
from troupe.backend.engines.local import LocalEngine
from troupe.backend.render.work import RenderSettings
from troupe.backend.scene.usd_loader import load_usd
from troupe.scenes.catalog import scene_path

scene = load_usd(scene_path("cornell"))
with LocalEngine(actors=3) as engine:
    start = time.perf_counter()
    result = engine.render(scene, RenderSettings(128, 128, spp=16, seed=1))
    seconds = time.perf_counter() - start
print(json.dumps({"seconds": seconds, "lost": len(result.lost), "reissued": result.reissued,
                  "image": hashlib.sha256(np.ascontiguousarray(result.image).tobytes()).hexdigest()}))
"""


def frame(faults: str | None, seed: int) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("TROUPE_FAULTS", "TROUPE_FAULTS_SEED")}
    if faults:
        env.update(TROUPE_FAULTS=faults, TROUPE_FAULTS_SEED=str(seed))
    done = subprocess.run([sys.executable, "-c", RENDER], env=env, capture_output=True, text=True, timeout=900,
                          check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seed", type=int, default=3)
    args = parser.parse_args(argv)
    clean = frame(None, args.seed)
    print("| faults | frame s | × clean | actors lost | units re-issued | image |")
    print("|---|---:|---:|---:|---:|---|")
    print(f"| none | {clean['seconds']:.2f} | 1.00 | 0 | 0 | |")
    for kind in KINDS:
        run = frame(kind, args.seed)
        same = "bitwise the clean one" if run["image"] == clean["image"] else "DIFFERENT"
        print(f"| {kind} | {run['seconds']:.2f} | {run['seconds'] / clean['seconds']:.2f} | {run['lost']} | "
              f"{run['reissued']} | {same} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
