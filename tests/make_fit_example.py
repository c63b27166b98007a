"""TEST-ONLY, TEMPORARY: writes docs/fit/hover_synthetic.csv, the worked example of
docs/fit.md, with tests/fitlogs.py's closed-loop generator (until quadrig's own loop runs
the Hover; see fitlogs.py). Run from the repository root:

    .venv/bin/python tests/make_fit_example.py
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

from fitlogs import Truth, closed_loop_log  # noqa: E402
from quadrig_mj.fit.logs import write_csv  # noqa: E402

#: The rig behind the example: the Hover with these changes (docs/fit.md).
EXAMPLE_TRUTH = Truth(kf_factor=1.1, kt_factor=0.9, damping=(0.01, 0.01, 0.01), com_m=0.005,
                      lag_s=0.02)

if __name__ == "__main__":
    log = closed_loop_log(EXAMPLE_TRUTH, duration_s=10.0, noise_rad=3e-4, seed=3)
    out = Path("docs/fit/hover_synthetic.csv")
    out.write_text(write_csv(log, digits=9))
    print(f"wrote {out} ({out.stat().st_size} bytes, {len(log)} samples)")
