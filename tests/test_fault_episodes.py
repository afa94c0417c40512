"""A fault is counted once per episode on the rig's side (issue 24): ``injected == detected``.

A slipped MUX stays slipped until the bench resynchronises it; a slip trigger that fires in
the meantime changes nothing, and the bench can only detect the episode once. The node used
to count every firing (77 injected, 62 detected on this run), so the accounting said faults
went unseen though nothing bad was logged.
"""

from __future__ import annotations

import contextlib
import io
import json

from bench.cli import main


def test_mux_slips_firing_while_slipped_count_as_one_episode(tmp_path):
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
        main(["run", "play", "--rig", "demo", "--cycles", "4", "--seed", "0", "--fault", "mux-slip:rate=0.05",
              "--json", "--quiet", "--out", str(tmp_path / "run.mcap")])
    result = json.loads(out.getvalue().strip().splitlines()[-1])
    slips = result["faults"]["mux-slip"]
    assert slips["injected"] > 10  # at 0.05 a tick, many slips fire while the MUX is still slipped
    assert slips["injected"] == slips["detected"]
    assert result["bad_samples_logged"] == 0
