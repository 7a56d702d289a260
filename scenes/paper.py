"""Regenerates the paper's three scenes: `python -m troupe.scenes.paper [--shared DIR]`.

Writes scenes/office.usdc, scenes/soda.usdc and scenes/conference.usdc from the public sources in
<shared>/scenes-src/ and prints the counts table of scenes/README.md.
"""
from __future__ import annotations

import argparse
import tempfile
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import conference
from .mgf import MGFScene, MGFWarning, View, read_mgf, write_usd

from .catalog import SCENES_DIR, SHARED_DIR as SHARED

RESOLUTION = (640, 480)
# Largest distance between a tessellated curved surface and the true one: 1 mm, well under a pixel's footprint
# (about 4 mm at 3 m for these views at 640 pixels across).
CHORD_METRES = 0.001


def look_at(eye, target, up, horizontal_degrees: float) -> View:
    """A view from `eye` towards `target` whose film has the aspect ratio of RESOLUTION."""
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    d = target - eye
    view = View(tuple(eye), tuple(d / np.linalg.norm(d)), tuple(up), horizontal_degrees, horizontal_degrees)
    return view.fit(*RESOLUTION)


@dataclass
class PaperScene:
    name: str
    title: str
    objects: int  # the paper's counts
    lights: int
    meters_per_unit: float
    up_axis: str
    view: View


# The MGF scenes carry no views. Both are seen from eye height (1.6 m above the floor) in the corner opposite the
# scene's main feature, looking across the room's diagonal at it with a 60° horizontal field, the way the
# Radiance example renderings of these models show them: the office from the door corner towards the corner desk,
# the bookcases and the blind-covered window; the soda shop from the front tables towards the counter, the
# freezers and the shelves of glasses. The points are in metres (the MGF files' units after their `xf -s`).
OFFICE_VIEW = look_at(eye=(2.05, 2.78, -2.05), target=(-1.0, 1.95, 1.1), up=(0, 1, 0), horizontal_degrees=60)
SODA_VIEW = look_at(eye=(-1.9, 1.6, -2.45), target=(0.9, 0.9, 3.2), up=(0, 1, 0), horizontal_degrees=60)

SCENES = {
    "office": PaperScene("office", "Model on top of Building 90", 3256, 3, 1.0, "Y", OFFICE_VIEW),
    "soda": PaperScene("soda", "An ice cream store", 22725, 5, 1.0, "Y", SODA_VIEW),
    "conference": PaperScene("conference", "LBL Building 90 third-floor conference room", 37220, 24,
                             conference.FEET, "Z", None),
}


def mgf_source(name: str, shared: Path, workdir: Path) -> Path:
    """The MGF file a scene is read from (the conference room's is converted into `workdir`)."""
    if name == "conference":
        return conference.write_mgf(workdir / "conference.mgf", shared / "scenes-src" / "conference")
    return shared / "scenes-src" / "mgf" / f"{name}.mgf"


def scene_view(name: str, shared: Path) -> View:
    if name == "conference":
        return conference.view(shared / "scenes-src" / "conference").fit(*RESOLUTION)
    return SCENES[name].view


def read_scene(name: str, shared: Path, workdir: Path) -> MGFScene:
    spec = SCENES[name]
    return read_mgf(mgf_source(name, shared, workdir), chord_tolerance=CHORD_METRES / spec.meters_per_unit)


def build(name: str, shared: Path = SHARED, out_dir: Path = SCENES_DIR) -> tuple[Path, MGFScene, list[str]]:
    """Converts one scene; returns the file written, the parsed scene and the warnings raised."""
    spec = SCENES[name]
    with tempfile.TemporaryDirectory() as tmp, warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", MGFWarning)
        scene = read_scene(name, shared, Path(tmp))
    out = out_dir / f"{name}.usdc"
    if out.exists():
        out.unlink()
    doc = f"{spec.title}: converted by troupe.scenes.paper from {shared}/scenes-src (see scenes/README.md)"
    write_usd(scene, out, scene_view(name, shared), resolution=RESOLUTION, meters_per_unit=spec.meters_per_unit,
              up_axis=spec.up_axis, doc=doc)
    return out, scene, [str(w.message) for w in caught]


def counts_row(name: str, scene: MGFScene) -> str:
    spec = SCENES[name]
    p = scene.primitives
    prims = sum(p.values())
    detail = ", ".join(f"{p[k]:,} {k}" for k in p if p[k])
    return (f"| {name} | {spec.objects:,} | {spec.lights} | {prims:,} ({detail}) | {scene.objects:,} | "
            f"{scene.glass_surfaces:,} | {scene.triangle_count:,} | {len(scene.emitters)} |")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--shared", type=Path, default=SHARED, help="the folder holding scenes-src/")
    parser.add_argument("names", nargs="*", default=list(SCENES), help="scenes to build (default: all)")
    args = parser.parse_args(argv)
    rows = []
    for name in args.names:
        start = time.perf_counter()
        out, scene, caught = build(name, args.shared)
        print(f"{out}: {out.stat().st_size / 1e6:.1f} MB in {time.perf_counter() - start:.1f} s, "
              f"{len(caught)} warnings")
        for message in caught:
            print("   ", message)
        rows.append(counts_row(name, scene))
    print("| scene | paper: objects | paper: lights | MGF primitives | MGF objects (`o`) | thin glass | "
          "triangles | emitters |")
    print("|---|---|---|---|---|---|---|---|")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
