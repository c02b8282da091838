"""The shared-softmax kernel's compiled CPU core (``csrc/shared_softmax_core.cpp``).

The package ships the C++ source, not a binary: on first use this module compiles it with the
machine's C++ compiler against the installed torch, caches the library, and loads it as torch
custom operators (``torch.ops.ampattention_shared_softmax``). Where it cannot (no compiler, a
failed build, a system other than Linux), :func:`core`
returns None and says why in :func:`status` (with a warning, once, unless it was turned off);
the kernel then runs its eager blocks, the same function in PyTorch calls.

* Cache: ``$AMPATTENTION_CACHE_DIR``, else ``$XDG_CACHE_HOME/ampattention``, else
  ``~/.cache/ampattention``. The file name is a hash of everything the binary depends on (the
  source, torch's version and headers' location, the compiler, its flags and the CPU's
  features, since it is built for this CPU), so a change of any of them builds a new one.
  Builds go to a temporary file first and are renamed into place: a half-written library is
  never loaded, and concurrent first uses (test workers) each finish or reuse a whole one.
* Digest: beside each library its build writes ``<library>.sha256`` (the library's SHA-256,
  in ``sha256sum`` format, replaced atomically) before renaming the library into place. A
  library is loaded only when its bytes hash to that digest; one without a digest file or
  with another digest (a file put there by other means, a truncated or changed one, the
  loser of two concurrent builds) is not loaded but rebuilt, with a log message. This proves
  that the file is the one a build of this module wrote, unchanged since; it does not stop
  someone who can write to the cache directory, who can write a digest too, so keep the
  cache your own.
* ``AMPATTENTION_NATIVE=0`` turns it off (the eager blocks run); ``CXX`` picks the compiler.

Nothing is downloaded; the only file loaded is one this module compiled from the shipped
source and recorded the digest of.
"""

from __future__ import annotations

import hashlib
import logging
import os
import platform
import shutil
import subprocess
import tempfile
import threading
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

logger = logging.getLogger(__name__)

SOURCE = Path(__file__).with_name("csrc") / "shared_softmax_core.cpp"
DIGEST_SUFFIX = ".sha256"
_NAMESPACE = "ampattention_shared_softmax"
_FLAGS = ("-O3", "-march=native", "-std=c++20", "-shared", "-fPIC", "-fopenmp")


@dataclass(frozen=True)
class NativeStatus:
    """Whether the compiled core is in use and, if not, why; ``library`` is its path."""

    available: bool
    reason: str
    library: Path | None = None


_lock = threading.Lock()
_status: NativeStatus | None = None
_warned = False


def cache_dir() -> Path:
    if explicit := os.environ.get("AMPATTENTION_CACHE_DIR"):
        return Path(explicit)
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "ampattention"


def _compiler() -> str | None:
    name = os.environ.get("CXX")
    if name:
        return shutil.which(name)
    for candidate in ("c++", "g++", "clang++"):
        if found := shutil.which(candidate):
            return found
    return None


def _cpu_features() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                return line
    except OSError:
        pass
    return platform.processor()


def _command(compiler: str, source: Path, output: Path) -> list[str]:
    torch_dir = Path(torch.__file__).parent
    abi = int(torch._C._GLIBCXX_USE_CXX11_ABI)
    lib = torch_dir / "lib"
    return [
        compiler,
        *_FLAGS,
        f"-D_GLIBCXX_USE_CXX11_ABI={abi}",
        f"-I{torch_dir / 'include'}",
        f"-I{torch_dir / 'include' / 'torch' / 'csrc' / 'api' / 'include'}",
        str(source),
        "-o",
        str(output),
        f"-L{lib}",
        "-lc10",
        "-ltorch_cpu",
        f"-Wl,-rpath,{lib}",
    ]


def _fingerprint(compiler: str) -> str:
    try:
        version = subprocess.run(
            [compiler, "--version"], capture_output=True, text=True, timeout=30
        ).stdout
    except (OSError, subprocess.SubprocessError):
        version = ""
    digest = hashlib.sha256()
    for part in (
        SOURCE.read_bytes(),
        torch.__version__.encode(),
        str(Path(torch.__file__).parent).encode(),
        compiler.encode(),
        version.encode(),
        " ".join(_FLAGS).encode(),
        _cpu_features().encode(),
    ):
        digest.update(part)
        digest.update(b"\0")
    return digest.hexdigest()[:20]


def digest_path(library: Path) -> Path:
    """Where the build of ``library`` records its digest."""
    return library.with_name(library.name + DIGEST_SUFFIX)


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as file:
        for block in iter(lambda: file.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _recorded_digest(library: Path) -> str | None:
    """The digest the library's build wrote beside it, or None when there is none readable."""
    try:
        text = digest_path(library).read_text(encoding="ascii")
    except (OSError, UnicodeDecodeError):
        return None
    fields = text.split()
    if len(fields) != 2 or fields[1] != library.name or len(fields[0]) != 64:
        return None
    return fields[0]


def _why_not_verified(library: Path) -> str | None:
    """None when ``library`` exists and hashes to the digest its build recorded; else why not."""
    if not library.exists():
        return "no library"
    recorded = _recorded_digest(library)
    if recorded is None:
        return f"{library} has no digest written by its build ({digest_path(library).name})"
    try:
        actual = _sha256(library)
    except OSError as error:
        return f"{library} cannot be read: {error}"
    if actual != recorded:
        return f"{library} does not match the digest its build wrote (sha256 {actual[:12]}…)"
    return None


def _write_digest(library: Path, digest: str) -> None:
    """Write ``library``'s digest file in one step (temporary file, fsync, rename)."""
    target = digest_path(library)
    handle, partial = tempfile.mkstemp(dir=target.parent, prefix=".digest-", suffix=".sha256")
    try:
        with os.fdopen(handle, "w", encoding="ascii") as file:
            file.write(f"{digest}  {library.name}\n")
            file.flush()
            os.fsync(file.fileno())
        os.chmod(partial, 0o644)  # mkstemp's 0600 would hide it from whoever may read the cache
        os.replace(partial, target)
    finally:
        if os.path.exists(partial):
            os.unlink(partial)


def build(directory: Path | None = None) -> Path:
    """Compile the core into ``directory`` (the cache by default) unless a verified build is
    there; return the library's path. A library there without its build's digest, or with
    another one, is compiled again (see the module docstring). Raises RuntimeError with the
    compiler's output when the build fails."""
    compiler = _compiler()
    if compiler is None:
        raise RuntimeError("no C++ compiler found (set CXX, or install g++ or clang++)")
    directory = directory or cache_dir()
    library = directory / f"shared_softmax_core-{_fingerprint(compiler)}.so"
    problem = _why_not_verified(library)
    if problem is None:
        return library
    if library.exists():
        logger.warning("ampattention: %s; building it again instead of loading it", problem)
    directory.mkdir(parents=True, exist_ok=True)
    handle, partial = tempfile.mkstemp(dir=directory, prefix=".building-", suffix=".so")
    os.close(handle)
    try:
        result = subprocess.run(
            _command(compiler, SOURCE, Path(partial)), capture_output=True, text=True
        )
        if result.returncode != 0:
            raise RuntimeError(
                f"compiling {SOURCE.name} failed ({compiler}):\n{result.stderr[-4000:]}"
            )
        # The digest goes first: a process that looks in between sees the old library (if
        # any) with the new digest, which does not match, so it builds rather than loads.
        _write_digest(library, _sha256(Path(partial)))
        os.replace(partial, library)  # atomic: readers see no library or a whole one
    finally:
        if os.path.exists(partial):
            os.unlink(partial)
    return library


def _load() -> NativeStatus:
    if os.environ.get("AMPATTENTION_NATIVE", "1") == "0":
        return NativeStatus(False, "turned off by AMPATTENTION_NATIVE=0")
    if platform.system() != "Linux":
        return NativeStatus(False, f"built only on Linux, not {platform.system()}")
    try:
        # Checked again just before loading: between a build and here, another process may
        # have replaced the library or its digest (two first uses building at once end with
        # one's digest beside the other's library when their builds differ by a byte). Such a
        # pair is built once more; what still fails the check is never loaded.
        for _ in range(2):
            library = build()
            problem = _why_not_verified(library)
            if problem is None:
                torch.ops.load_library(str(library))
                return NativeStatus(True, "compiled", library)
    except (RuntimeError, OSError) as error:
        return NativeStatus(False, str(error))
    return NativeStatus(False, f"not loaded: {problem}")


def status() -> NativeStatus:
    """Builds and loads the core on the first call (thread-safe); later calls are free."""
    global _status
    if _status is None:
        with _lock:
            if _status is None:
                _status = _load()
    return _status


def core() -> Any:
    """The loaded operators (``forward``, ``backward``), or None when unavailable.

    Typed ``Any``: the operators live in a ``torch.ops`` namespace made at load time, which no
    stub describes."""
    return getattr(torch.ops, _NAMESPACE) if status().available else None


def warn_unavailable() -> None:
    """Says once per process that the eager blocks run instead, and why (not when turned off)."""
    global _warned
    current = status()
    if current.available or _warned or current.reason.startswith("turned off"):
        return
    _warned = True
    warnings.warn(
        "ampattention: the compiled CPU core is unavailable, so the shared-softmax kernel runs "
        f"as PyTorch calls (slower; AMPATTENTION_NATIVE=0 silences this): {current.reason}",
        RuntimeWarning,
        stacklevel=3,
    )
