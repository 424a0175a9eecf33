"""Where numba caches the compiled kernels: a directory named after the sources they were built from.

numba keys a cached kernel on its own file only, so after an update (a `git pull` on an editable
install) a kernel whose callees or constants in other files changed would load stale, silently.
So the cache lives in `posedot-<digest>` under the usual root (NUMBA_CACHE_DIR if set, else the
package's __pycache__, else ~/.cache/numba), the digest taken over every source file of posedot
and posedot_service: any change starts a fresh cache. POSEDOT_KERNEL_CACHE=plain leaves numba's
own rule (scripts/mutate.py builds its caches by hand).
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import shutil
import sys
from pathlib import Path

PREFIX = "posedot-"


def source_files() -> list[Path]:
    """posedot's modules and, if installed, the service's (found without importing it)."""
    dirs = [Path(__file__).parent]
    spec = importlib.util.find_spec("posedot_service")
    if spec is not None and spec.submodule_search_locations:
        dirs += [Path(d) for d in spec.submodule_search_locations]
    return sorted(f for d in dirs for f in d.glob("*.py"))


def digest(files) -> str:
    """12 hex digits over the files' names and contents (not their times: a checkout rewrites those)."""
    h = hashlib.sha256()
    for f in files:
        h.update(f.name.encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()[:12]


def _default_root() -> tuple[Path, bool]:
    """(root, whether it is this tree's own): the package's __pycache__ where writable, as numba's default."""
    here = Path(__file__).parent
    if os.access(here, os.W_OK):
        return here / "__pycache__", True
    return Path.home() / ".cache" / "numba", False


def key_kernel_cache() -> None:
    """Points numba's cache at this source's own directory (before any kernel is compiled or loaded)."""
    if os.environ.get("POSEDOT_KERNEL_CACHE") == "plain":
        return
    name = PREFIX + digest(source_files())
    given = os.environ.get("NUMBA_CACHE_DIR")
    if given and Path(given).name == name:
        return  # keyed already (a child of a keyed process)
    root, own = (Path(given), False) if given else _default_root()
    keyed = root / name
    os.environ["NUMBA_CACHE_DIR"] = str(keyed)
    if "numba" in sys.modules:  # numba read the variable at its import
        sys.modules["numba"].config.CACHE_DIR = str(keyed)
    if own:  # this tree's older caches: no other source reads them
        for old in root.glob(PREFIX + "*"):
            if old.name != name and old.is_dir():
                shutil.rmtree(old, ignore_errors=True)
