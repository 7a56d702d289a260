"""The suite's rule for skips: a test that the README's set-up can make runnable never skips.

A skip — for a module that is not installed, a file of ../shared that is missing, a Debian package that is not
there — is reported as a failure, naming what was missing. Only a test marked `may_skip` (it needs what the set-up
cannot give: root for network namespaces, say) may skip, and CI lists those skips (`-rs`).
"""
from __future__ import annotations

from importlib import metadata

import pytest


def _blender_version() -> tuple[int, ...]:
    try:
        return tuple(int(part) for part in metadata.version("bpy").split(".")[:2])
    except metadata.PackageNotFoundError:
        return ()


# Blender 5.3's inputs that Blender 5.0 lacks (the Principled BSDF's Thin Wall): their file runs in .venv-bpy53, by
# tests/test_blender_bpy53.py, and is no test of this suite's bpy 5.0.1 at all (so it is not collected, not skipped).
collect_ignore = ["test_blender_thin_wall.py"] if _blender_version() < (5, 3) else []


def _reason(longrepr) -> str:
    return longrepr[2] if isinstance(longrepr, tuple) else str(longrepr)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    if report.skipped and not hasattr(report, "wasxfail") and item.get_closest_marker("may_skip") is None:
        report.outcome = "failed"
        report.longrepr = f"skipped, but the README's set-up provides what it needs: {_reason(report.longrepr)}"


@pytest.hookimpl(hookwrapper=True)
def pytest_make_collect_report(collector):
    outcome = yield
    report = outcome.get_result()
    if report.skipped:  # a module-level importorskip
        report.outcome = "failed"
        report.longrepr = f"skipped, but the README's set-up provides what it needs: {_reason(report.longrepr)}"
