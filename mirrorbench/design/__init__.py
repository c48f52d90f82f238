"""Design a mirror-and-marker rig before building it: ``mirrorbench design DESIGN.toml``.

Modules: :mod:`.space` (the design file and its validation), :mod:`.limits` (the detection-rate
model from the calibrated stream's limits), :mod:`.fast` (the optics-level objectives),
:mod:`.search` (NSGA-II and the Pareto front), :mod:`.rendered` (re-scoring by rendering),
:mod:`.report` (plots, sheets, README), :mod:`.commands` (the CLI).
"""
