"""The core is pure numerics: importing it, or its offline CLI, loads no transport or wire codec."""

import subprocess
import sys


def test_import_posedot_needs_no_zenoh_and_no_codecs():
    code = (
        "import sys, posedot, posedot.cli, posedot.batch, posedot.streaming, posedot.multistream; "
        "print(sorted(m for m in ('zenoh', 'msgpack', 'posedot_service') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
