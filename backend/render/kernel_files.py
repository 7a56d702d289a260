"""The compiled kernels as data: which host can use whose, and the bundle that carries them to another host.

A kernel compiled for one host runs on any host with the same `host_key`: the tracer's sources and numba's version
(the cache folder's name), Python's version and ABI (in numba's file names) and the CPU that numba compiled for (the
LLVM target, CPU name and features, which numba's index keys each kernel by). `bundle()` packs this host's cached
kernels, each file with its SHA-256, in a versioned msgpack map; `install(data)` on another host checks the key and
every digest before it writes a file, and then the host loads the kernels as if it had compiled them.

What travels is numba's own cache files, which numba reads with pickle: a host that installs a bundle trusts its
sender as much as one that runs the machine code the sender compiled, which is what a kernel is. The bundle's own
format is explicit; nothing of it is unpickled before its key and digests have been checked.
"""
from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path, PurePosixPath

import msgpack

from .jit import KERNEL_CACHE

BUNDLE_FORMAT = 1
_SUFFIXES = (".nbi", ".nbc")


class BundleError(ValueError):
    """A bundle that cannot be installed as it is (its reason in the message)."""


def python_tag() -> str:
    """The part of numba's cache file names that names the Python: its version and ABI flags."""
    return f"py{sys.version_info[0]}{sys.version_info[1]}{getattr(sys, 'abiflags', '')}"


def host_key() -> str:
    from numba.core.registry import cpu_target

    target = "|".join(map(str, cpu_target.target_context.codegen().magic_tuple()))
    return hashlib.sha256(f"{KERNEL_CACHE.name}|{python_tag()}|{target}".encode()).hexdigest()[:24]


def _marker() -> Path:
    return KERNEL_CACHE / f".warm-{host_key()}"


def is_warm() -> bool:
    """Whether this host's kernels are in the cache (a warm, or an installed bundle, completed here)."""
    return _marker().exists()


def mark_warm() -> None:
    _marker().touch()


def _files() -> list[Path]:
    tag = f".{python_tag()}."
    return sorted(p for p in KERNEL_CACHE.rglob("*") if p.suffix in _SUFFIXES and tag in p.name and p.is_file())


def bundle() -> bytes | None:
    """This host's kernels as a bundle, or None where they are not in the cache."""
    if not is_warm():
        return None
    files = []
    for path in _files():
        content = path.read_bytes()
        files.append([path.relative_to(KERNEL_CACHE).as_posix(), hashlib.sha256(content).hexdigest(), content])
    return msgpack.packb({"format": BUNDLE_FORMAT, "key": host_key(), "files": files}, use_bin_type=True)


def bundle_key(data: bytes) -> str | None:
    """The host key a bundle was made for (None if it is no bundle)."""
    try:
        value = msgpack.unpackb(data, raw=False)
    except (ValueError, msgpack.ExtraData, msgpack.FormatError, msgpack.StackError):
        return None
    return value.get("key") if isinstance(value, dict) else None


def install(data: bytes) -> bool:
    """Write a bundle's kernels into this host's cache if it was made for this host's key (True), else leave the
    cache alone (False: the host compiles its own). A bundle for this key that is malformed or whose files do not
    match their digests is a BundleError, and nothing of it is written. The caller holds the compile lock."""
    try:
        value = msgpack.unpackb(data, raw=False)
    except (ValueError, msgpack.ExtraData, msgpack.FormatError, msgpack.StackError) as err:
        raise BundleError(f"a kernel bundle is not msgpack: {err}") from None
    if not isinstance(value, dict) or value.get("format") != BUNDLE_FORMAT:
        raise BundleError(f"a kernel bundle of format {value.get('format') if isinstance(value, dict) else None!r}; "
                          f"this host reads format {BUNDLE_FORMAT}")
    if value.get("key") != host_key():
        return False
    files = value.get("files")
    if not isinstance(files, list):
        raise BundleError("a kernel bundle without a list of files")
    checked = []
    for entry in files:
        if not (isinstance(entry, list) and len(entry) == 3 and isinstance(entry[0], str)
                and isinstance(entry[2], bytes)):
            raise BundleError(f"a kernel bundle's file entry is malformed: {str(entry)[:80]}")
        name, digest, content = entry
        relative = PurePosixPath(name)
        if relative.is_absolute() or ".." in relative.parts or relative.suffix not in _SUFFIXES:
            raise BundleError(f"a kernel bundle names a file outside the kernel cache: {name!r}")
        if hashlib.sha256(content).hexdigest() != digest:
            raise BundleError(f"a kernel bundle's {name} does not match its digest")
        checked.append((KERNEL_CACHE / relative, content))
    for path, content in checked:
        path.parent.mkdir(parents=True, exist_ok=True)
        partial = path.with_name(path.name + f".{os.getpid()}.partial")
        partial.write_bytes(content)
        os.replace(partial, path)
    mark_warm()
    return True
