"""How the tracer's kernels are compiled: numba, nopython, without the GIL, cached on disk.

numba keys its cache by each function's own file and its timestamp, not by the modules that function calls, so a
changed BSDF would leave a stale kernel in the cache. The cache folder is therefore named by a hash of every source
file of `render/`: a new version of the tracer compiles into a folder of its own, once per host, and an old one is
never loaded. `TROUPE_KERNEL_CACHE` chooses the parent folder (default: the user's cache folder).

Every kernel module imports `njit` from here before it defines a kernel, which is what sets numba's cache folder
in time.
"""
from __future__ import annotations

import contextlib
import hashlib
import os
from pathlib import Path

import numba

RENDER_DIR = Path(__file__).resolve().parent


def source_hash() -> str:
    digest = hashlib.sha256(numba.__version__.encode())
    for path in sorted(RENDER_DIR.rglob("*.py")):
        digest.update(path.relative_to(RENDER_DIR).as_posix().encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def cache_root() -> Path:
    chosen = os.environ.get("TROUPE_KERNEL_CACHE")
    if chosen:
        return Path(chosen)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "troupe" / "kernels"


KERNEL_CACHE = cache_root() / source_hash()
numba.config.CACHE_DIR = str(KERNEL_CACHE)


def njit(*args, **options):
    """numba.njit with the tracer's options: cached, GIL released, IEEE arithmetic (no fastmath, so that an image is
    the same bits on every host of the same instruction set)."""
    options.setdefault("cache", True)
    options.setdefault("nogil", True)
    options.setdefault("error_model", "numpy")
    return numba.njit(*args, **options)


@contextlib.contextmanager
def compile_lock():
    """Held while a process compiles or loads the kernels, so that on a new host the actors starting together
    compile once: the first takes the lock and fills the cache, the others wait and then load from it."""
    KERNEL_CACHE.mkdir(parents=True, exist_ok=True)
    with open(KERNEL_CACHE / ".lock", "a+b") as lock:
        if os.name == "nt":
            import msvcrt

            lock.seek(0)
            while True:
                try:
                    msvcrt.locking(lock.fileno(), msvcrt.LK_LOCK, 1)
                    break
                except OSError:  # LK_LOCK gives up after ten seconds; a cold compile may take longer
                    continue
            try:
                yield
            finally:
                lock.seek(0)
                msvcrt.locking(lock.fileno(), msvcrt.LK_UNLCK, 1)
        else:
            import fcntl

            fcntl.flock(lock.fileno(), fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(lock.fileno(), fcntl.LOCK_UN)
