"""`bench rig serve --json`: a script reads when the rig is ready, where, and what it did, as JSON lines."""

from __future__ import annotations

import json
import signal
import subprocess
import sys

import pytest


@pytest.mark.crossprocess
def test_serve_says_serving_then_stopped_as_json_lines_on_stdout(udp_url):
    proc = subprocess.Popen([sys.executable, "-m", "bench", "rig", "serve", "--rig", "demo", "--transport", udp_url,
                             "--json"], stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        ready = json.loads(proc.stdout.readline())  # blocks until the node serves (or the process ends)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert ready == {"serving": {"rig": "demo", "node": 1, "url": udp_url}}
    stopped = json.loads(out)
    assert proc.returncode == 0 and stopped["stopped"]["faults_fired"] == {} and "tick" in stopped["stopped"]
    assert f"serving rig 'demo' as node 1 on {udp_url}" in err  # the operator's line stays on stderr
