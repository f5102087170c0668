"""A reader that stops early (``omnibench ... | head -1``) ends the command quietly, as with Unix tools."""

import subprocess
import sys


def test_closed_stdout_ends_quietly():
    # 1100 JSON rows (> 100 kB) overflow the pipe's buffer, so a write meets the closed pipe
    proc = subprocess.Popen([sys.executable, "-m", "omnibench", "scenes", "list", "--scenes", "demo", "--json"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    first = proc.stdout.readline()
    proc.stdout.close()                       # the reader goes away after one line
    err = proc.stderr.read().decode()
    rc = proc.wait(timeout=120)
    assert first.startswith(b"{")
    assert rc == 141
    assert "Traceback" not in err and "error" not in err
