"""What a new Blender user waits for: `troupe blender install`, then the first F12 and the first `blender -b` frame.

    .venv/bin/python benchmarks/first_render.py [--samples 16]

Under a fresh HOME (so no kernel cache, no add-on, no wheels beyond pip's own download cache): the install's wall
time (it compiles the tracer's kernels for Blender's Python, once per host); then, in Blender's interface under
Xvfb, F12 pressed to the render's completion, in two Blender sessions (the first F12 after install, then the first
F12 of the next session, whose actors start with the kernels already cached); then the whole
`blender -b scene.blend -E TROUPE -f 1` process. The scene is the test suite's (tests/test_blender_binary.py: a
plane, a subdivided sphere and an area light, 64×48) with the samples asked for. Needs Debian's blender, Xvfb,
xdotool and ImageMagick (scripts/test.sh installs them).
"""
from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))
import test_blender_binary as blender  # noqa: E402  (the suite's own way to drive a real Blender)


def start_display():
    number = next(n for n in range(90, 200) if not os.path.exists(f"/tmp/.X11-unix/X{n}"))
    server = subprocess.Popen(["Xvfb", f":{number}", "-screen", "0", "1280x800x24", "-nolisten", "tcp"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    while not os.path.exists(f"/tmp/.X11-unix/X{number}"):
        time.sleep(0.1)
    return server, f":{number}"


def f12_seconds(home: Path, scene: Path, display: str, out: Path, samples: int) -> float:
    """From F12 pressed in a freshly started Blender to the render's completion."""
    out.mkdir()
    gui = blender.Interface(home, scene, display, out, samples=samples)
    try:
        pressed = gui.press("F12", r"^Blender \[")
        return gui.wait_for("complete", 300) - pressed
    except AssertionError:
        print((out / "blender.log").read_text()[-4000:], file=sys.stderr)
        raise
    finally:
        gui.quit()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--samples", type=int, default=16)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="troupe-first-") as folder:
        root = Path(folder)
        home = root / "home"
        home.mkdir()
        env = {k: v for k, v in blender.blender_env(home).items() if k != "TROUPE_KERNEL_CACHE"}
        start = time.perf_counter()
        done = subprocess.run([str(blender.TROUPE), "blender", "install", "--blender", blender.BLENDER], env=env,
                              capture_output=True, text=True)
        install = time.perf_counter() - start
        if done.returncode != 0:
            sys.exit(done.stdout + done.stderr)
        kernels = re.search(r"kernels ready in [0-9.]+ s", done.stdout).group(0)
        (root / "make_scene.py").write_text(blender.MAKE_SCENE)
        scene = root / "scene.blend"
        subprocess.run([blender.BLENDER, "-b", "--python-exit-code", "1", "--python", str(root / "make_scene.py"),
                        "--", str(scene)], env=env, capture_output=True, check=True)
        server, display = start_display()
        try:
            f12 = [f12_seconds(home, scene, display, root / f"gui{n}", args.samples) for n in (1, 2)]
        finally:
            server.terminate()
        start = time.perf_counter()
        subprocess.run([blender.BLENDER, "-b", str(scene), "-E", "TROUPE", "-o", str(root / "frame_####"), "-F",
                        "OPEN_EXR", "-f", "1"], env=env, capture_output=True, check=True)
        headless = time.perf_counter() - start
    result = {"install_seconds": install, "install_says": kernels, "first_f12_seconds": f12[0],
              "warm_f12_seconds": f12[1], "blender_b_frame_seconds": headless, "samples": args.samples}
    print(f"troupe blender install: {install:.1f} s ({kernels})")
    print(f"F12 pressed to complete: the first after install {f12[0]:.2f} s, in the next Blender session "
          f"{f12[1]:.2f} s")
    print(f"blender -b … -f 1, the whole process: {headless:.2f} s")
    if args.json:
        args.json.write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
