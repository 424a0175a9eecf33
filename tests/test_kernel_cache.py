"""numba's cache keyed on the sources (posedot.kernel_cache): a changed file anywhere loads no stale kernel."""

import json
import os
import subprocess
import sys

from posedot.kernel_cache import PREFIX, digest, source_files

PROBE = ("import json, os, posedot.regression as r, posedot_service.fastwire as f; "
         "print(json.dumps([os.environ.get('NUMBA_CACHE_DIR'), r.prefix_sums._cache._cache_path, f._parse_poses._cache._cache_path]))")


def _where(env: dict) -> list:
    env = {k: v for k, v in {**os.environ, **env}.items() if v is not None}
    return json.loads(subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, check=True).stdout)


def test_the_digest_follows_the_contents_not_the_times(tmp_path):
    a, b = tmp_path / "a.py", tmp_path / "b.py"
    a.write_text("X = 1\n")
    b.write_text("Y = 2\n")
    before = digest([a, b])
    os.utime(a, (1, 1))
    assert digest([a, b]) == before
    b.write_text("Y = 3\n")
    assert digest([a, b]) != before
    assert any(f.name == "regression.py" for f in source_files()) and any(f.name == "fastwire.py" for f in source_files())


def test_every_kernel_is_cached_under_the_sources_own_directory(tmp_path):
    """posedot's kernels and the service's, and a child process keeps the same directory (no nesting)."""
    keyed = str(tmp_path / (PREFIX + digest(source_files())))
    env, lib, service = _where({"NUMBA_CACHE_DIR": str(tmp_path), "POSEDOT_KERNEL_CACHE": None})
    assert env == keyed and lib.startswith(keyed + os.sep) and service.startswith(keyed + os.sep)
    assert _where({"NUMBA_CACHE_DIR": keyed, "POSEDOT_KERNEL_CACHE": None})[0] == keyed


def test_plain_leaves_numba_s_own_rule(tmp_path):
    env, lib, _ = _where({"NUMBA_CACHE_DIR": str(tmp_path), "POSEDOT_KERNEL_CACHE": "plain"})
    assert env == str(tmp_path) and PREFIX not in lib
