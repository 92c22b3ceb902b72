#!/usr/bin/env python
"""Gain and tank-parameter sweeps over thousands of controller/human pairs in parallel (issue 7).

Examples:
    python sweep.py --config configs/sweeps/paper_tanks.yaml --out out/paper_tanks
    python sweep.py --config configs/sweeps/population.yaml --out out/pop --device cuda:0 --chunk 16384
    python sweep.py --config configs/sweeps/gain_grid.yaml --out out/grid --limit 8 --seconds 2 \\
        --rrd out/grid/rrd --rrd-pairs 0,5
Writes DIR/results.csv and DIR/summary.json (CONTRACTS §3) and DIR/plot_<parameter>.png; see docs/sweep.md.
"""

import sys

from atp_warp.sweep.cli import main

if __name__ == "__main__":
    sys.exit(main())
