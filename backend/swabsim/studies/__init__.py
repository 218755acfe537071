"""Studies: the job-kind table (:mod:`.kinds`), the job parameters (:mod:`.params`), insertion paths in
clinical terms, and one module per kind (simulate, optimize, sweep, perturb, spans, ...).

Every module of this package is imported when the job-kind table loads, and the CLI builds its parser
from that table: so no module here imports the engine (``swabsim.physics``, ``swabsim.anatomy``: numba),
matplotlib, trimesh, scipy.optimize / scipy.spatial or distributed at its top. Those are imported inside
the functions that run a job (``tests/test_imports.py`` checks that the parser loads none of them).
"""
