"""The add-on is a thin RenderEngine: it reaches the engines only through their interface (engine.Engine), and
leaves the actor processes to them. Checked on the add-on's source, since a Blender session cannot show a private
attribute read or a signal sent."""
from __future__ import annotations

import ast
from pathlib import Path

ADDON = Path(__file__).resolve().parents[1] / "addon"
# What only the engine that owns the actor processes may do to them.
PROCESS_CONTROL = {("os", "kill"), ("os", "killpg"), ("os", "setpriority"), ("signal", "signal"),
                   ("multiprocessing", "set_executable")}
PROCESS_METHODS = {"terminate", "kill", "send_signal", "pids"}


def _violations(source: str, filename: str) -> list[str]:
    found = []
    for node in ast.walk(ast.parse(source, filename)):
        where = f"{filename}:{getattr(node, 'lineno', '?')}"
        if isinstance(node, ast.Attribute):
            owner = node.value.id if isinstance(node.value, ast.Name) else None
            private = node.attr.startswith("_") and not node.attr.startswith("__")
            if private and owner not in ("self", "cls"):
                found.append(f"{where}: reads {ast.unparse(node)}, a private attribute of another object")
            if (owner, node.attr) in PROCESS_CONTROL:
                found.append(f"{where}: {owner}.{node.attr} controls processes")
            if node.attr in PROCESS_METHODS and owner not in ("self", "cls"):
                found.append(f"{where}: {ast.unparse(node)} reaches into the engine's processes")
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            names = [a.name for a in node.names] + [getattr(node, "module", None) or ""]
            if any(n == "signal" or n.startswith("multiprocessing") for n in names):
                found.append(f"{where}: imports {', '.join(n for n in names if n)}")
    return found


def test_the_addon_uses_only_the_engine_interface_and_signals_no_process():
    sources = sorted(ADDON.glob("*.py"))
    assert len(sources) >= 5  # the add-on's modules are where this test looks
    found = [v for path in sources for v in _violations(path.read_text(), path.name)]
    assert not found, "\n".join(found)


def test_the_check_sees_what_the_addon_used_to_do():
    # The add-on's cancel before the engine interface had one, and its start-up: each is caught.
    old = '''
import multiprocessing, os, signal
def cancel(backend):
    master = getattr(backend, "_master", None)
    backend._master.stop()
    for pid in backend.pids:
        os.kill(pid, signal.SIGTERM)
    multiprocessing.set_executable("python")
'''
    found = _violations(old, "old.py")
    assert any("backend._master" in v for v in found)
    assert any("backend.pids" in v for v in found)
    assert any("os.kill" in v for v in found)
    assert any("multiprocessing.set_executable" in v for v in found)
    assert any("imports multiprocessing" in v for v in found)
