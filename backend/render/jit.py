"""How the tracer's kernels are compiled: numba, nopython, without the GIL, cached on disk, and carried between hosts.

numba keys its cache by each function's own file, not by the modules that function calls, so a changed BSDF would
leave a stale kernel in the cache. The cache folder is therefore named by a hash of every source file of `render/`
(and numba's version): a new version of the tracer compiles into a folder of its own, once per host, and an old one
is never loaded. `TROUPE_KERNEL_CACHE` chooses the parent folder (default: the user's cache folder).

Inside it, a kernel's files are named by its source file's place in `render/`, not by where Troupe is installed
(`TracerCacheLocator`), and numba's index keys each compiled kernel by the CPU it was compiled for. So the files
are data: the same on every host of one CPU model and features, one Python and one numba, whatever its path. That
is the `host_key`; `bundle()` packs this host's kernels, and a host whose key matches a bundle's `install`s it
instead of compiling (a Ray host gets its master's bundle with its first scene).

Every kernel module imports `njit` from here before it defines a kernel, which is what registers the locator in
time.
"""
from __future__ import annotations

import contextlib
import hashlib
import os
import time
from pathlib import Path

import numba
from numba.core import event, types
from numba.core.caching import CacheImpl, _CacheLocator, _SourceFileBackedLocatorMixin
from numba.core.codegen import JITCodeLibrary
from numba.core.compiler import Compiler
from numba.core.registry import CPUDispatcher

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


class TracerCacheLocator(_SourceFileBackedLocatorMixin, _CacheLocator):
    """Caches the functions of `render/` in KERNEL_CACHE, in a folder named by their file's place in `render/`
    (numba's own locators name it by the file's absolute path, so that another install of the same sources, on
    this host or another, would not find it). The source stamp is numba's: a hash of the file's content."""

    def __init__(self, py_func, py_file):
        self._py_file = py_file
        self._lineno = py_func.__code__.co_firstlineno
        self._cache_path = str(KERNEL_CACHE / Path(py_file).resolve().parent.relative_to(RENDER_DIR))

    def get_cache_path(self):
        return self._cache_path

    @classmethod
    def from_function(cls, py_func, py_file):
        if not Path(py_file).resolve().is_relative_to(RENDER_DIR):
            return None
        return super().from_function(py_func, py_file)


if TracerCacheLocator not in CacheImpl._locator_classes:
    CacheImpl._locator_classes.insert(0, TracerCacheLocator)


def njit(*args, **options):
    """numba.njit with the tracer's options: cached, GIL released, IEEE arithmetic (no fastmath, so that an image is
    the same bits on every host of the same instruction set)."""
    options.setdefault("cache", True)
    options.setdefault("nogil", True)
    options.setdefault("error_model", "numpy")
    options.setdefault("no_cfunc_wrapper", True)  # nothing takes a kernel's address as a first-class function
    return numba.njit(*args, **options)


class LeafDispatcher(CPUDispatcher):
    """A function the kernels call, compiled once per argument types and, as a rule, inlined by LLVM.

    Each leaf is typed once on its own (numba's IR inlining would type it again inside every caller, which made the
    flattened kernel's type inference grow past a minute), with constant arguments typed as their plain types: a
    literal `0` or `2` would otherwise compile one more copy of the leaf and of everything it calls. Leaves have no
    CPython wrapper and no cache of their own: the kernels that inline them are what is cached. A call from Python
    (a test) goes to a twin compiled with the wrapper."""

    _twin = None

    def get_call_template(self, args, kws):
        return super().get_call_template(tuple(types.unliteral(a) for a in args),
                                         {k: types.unliteral(v) for k, v in kws.items()})

    def __call__(self, *args, **kws):
        if self._twin is None:
            self._twin = numba.njit(**{**self.targetoptions, "no_cpython_wrapper": False})(self.py_func)
        return self._twin(*args, **kws)


class _EnvlessCodegen:
    """The codegen as a leaf's library shows it to numba: a leaf has no machine code, so no environment of its own
    to point at (the kernels' own is what their code reads)."""

    def __init__(self, codegen):
        self._codegen = codegen

    def set_env(self, env_name, env):
        pass

    def __getattr__(self, name):
        return getattr(self._codegen, name)


class LeafLibrary(JITCodeLibrary):
    """A leaf's code, optimised as numba optimises every function's but never made machine code: it only runs
    linked into the kernels that call it, whose modules are made machine code (and cached) whole. numba's own
    library would emit each leaf's module, with everything linked into it, as machine code of its own, never run:
    about 12 ms a leaf, 1.6 s of a cold compile. The kernel's module, and so its code, is the same either way."""

    def get_pointer_to_function(self, name):
        return 0

    @property
    def codegen(self):
        return _EnvlessCodegen(self._codegen)

    def _finalize_final_module(self):
        self._finalize_dynamic_globals()
        self._verify_declare_only_symbols()
        self._finalized = True


class LeafCompiler(Compiler):
    """numba's pipeline, compiling into a LeafLibrary."""

    def compile_extra(self, func):
        if self.state.library is None:
            self.state.library = LeafLibrary(self.state.targetctx.codegen(), func.__qualname__)
        return super().compile_extra(func)


def leaf(function=None, *, inline: bool = True):
    """A function of the tracer that kernels call (see LeafDispatcher). `inline=False` leaves it to LLVM whether
    to inline it: for the larger functions called from several places, whose copies would only grow the kernel."""
    def make(function):
        return LeafDispatcher(py_func=function, locals={}, pipeline_class=LeafCompiler, targetoptions={
            "nogil": True, "error_model": "numpy", "no_cfunc_wrapper": True, "no_cpython_wrapper": True,
            "forceinline": inline})

    return make if function is None else make(function)


@contextlib.contextmanager
def compile_events():
    """The functions numba compiled while inside, outermost first: (name, seconds, functions compiled within it).
    A kernel's leaves are compiled within it."""
    compiled: list[tuple[str, float, int]] = []
    open_compiles: list[list] = []

    class Recorder(event.Listener):
        def on_start(self, ev):
            function = ev.data["dispatcher"].py_func
            open_compiles.append([f"{function.__module__.rsplit('.', 1)[-1]}.{function.__qualname__}",
                                  time.perf_counter(), 0])

        def on_end(self, ev):
            name, start, within = open_compiles.pop()
            if open_compiles:
                open_compiles[-1][2] += within + 1
            else:
                compiled.append((name, time.perf_counter() - start, within))

    with event.install_listener("numba:compile", Recorder()):
        yield compiled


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
