"""The files of ../shared that the tests read are the ones the tests were written against: each one's sha256 is in
tests/shared_files.sha256, and every file of the folders it covers is listed there.

What reads them: refs/ the Mitsuba reference (test_tracer, test_image_io, test_anchors); scenes-src/cornell the
Cornell box's source (test_usd_loader, test_anchors); scenes-src/mgf and scenes-src/conference the paper's scenes
(test_mgf)."""
from __future__ import annotations

import hashlib
from pathlib import Path

from troupe.scenes.catalog import SHARED_DIR

MANIFEST = Path(__file__).with_name("shared_files.sha256")
FOLDERS = ("refs", "scenes-src/cornell", "scenes-src/mgf", "scenes-src/conference")


def manifest() -> dict[str, str]:
    """Path from ../shared -> sha256, as the manifest lists them."""
    entries = {}
    for line in MANIFEST.read_text().splitlines():
        if line and not line.startswith("#"):
            digest, path = line.split(maxsplit=1)
            entries[path] = digest
    return entries


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def test_the_shared_files_the_tests_read_are_the_ones_they_were_written_against():
    listed = manifest()
    assert all(any(path.startswith(f"{folder}/") for folder in FOLDERS) for path in listed)
    problems = []
    for path, digest in sorted(listed.items()):
        file = SHARED_DIR / path
        if not file.is_file():
            problems.append(f"{file} is missing (the README's set-up puts ../shared beside the checkout)")
        elif sha256(file) != digest:
            problems.append(f"{file} has sha256 {sha256(file)}, not the {digest} of {MANIFEST.name}: it changed "
                            "since the tests were written against it")
    for folder in FOLDERS:
        for file in sorted((SHARED_DIR / folder).rglob("*")):
            if file.is_file() and file.relative_to(SHARED_DIR).as_posix() not in listed:
                problems.append(f"{file} is not in {MANIFEST.name}: a file the tests may read, never checked")
    assert not problems, "\n".join(problems)
