"""Controller/human pairs in parallel: gain and tank-parameter sweeps (issue 7, ``sweep.py``).

* :mod:`.wearer`      the simulated wearer: de Leva-scaled rigid arm, clip intentions, impedance, disturbances
* :mod:`.params`      the pair parameters by dotted config name, validated; gain-condition check
* :mod:`.plan`        sweep configs (grid / random), the checked list of pairs and the rejected ones
* :mod:`.pairs_warp`  N pairs batched in Warp (wearer + exo + passivity controller + tanks [+ refiner])
* :mod:`.single`      the same pair as one numpy instance (hardware-path pieces): the twin for tests
* :mod:`.runner`      chunks, CONTRACTS §3 outputs, plots
* :mod:`.rrd`         rerun logs of chosen pairs
* :mod:`.cli`         ``sweep.py``

Warp is imported only by :mod:`.pairs_warp` (and the runner / CLI when they run a batch). docs/sweep.md has the
model, the outputs and what the shipped configs show.
"""
