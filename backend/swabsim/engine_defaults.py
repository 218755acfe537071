"""The engine's default values, each written once: the physics' dataclasses and signatures
(``SwabParams``, ``ContactParams``, ``Controller``, ``simulate_batch``) take their defaults from here,
and so does the parameter table of the job kinds (``studies/params.py``), which gives them their
units, ranges and names for the CLI, the REST API and the viewer.

A module of plain numbers with no imports, so that the CLI's parser and the service's schemas can
read the defaults without loading the engine (numba); ``tests/test_imports.py`` keeps it so.
"""

#: integrator (the paper's): the largest step and the time limit of one insertion, s
DT = 1e-3
TIME_LIMIT = 7.0
#: largest travel of a swab point per step, in swab radii, per tissue preset (physics/simulate.py)
MAX_STEP_TRAVEL = {"paper": 0.25, "mucosa": 0.125}

#: the swab (polystyrene shaft; the paper's)
NODES = 31
LENGTH = 0.15  #: m
RADIUS = 1e-3  #: m
YOUNGS_MODULUS = 3e9  #: Pa

#: tissue
TISSUE = "paper"
CONTACT_SCHEME = "implicit"

#: the controller on the grasp (physics/controllers.py)
CONTROLLER = "constant-force"
SPEED = 0.05  #: m/s
RAMP_TIME = 0.05  #: s
ADMITTANCE = (0.5, 10.0, 20.0)  #: M kg, B N s/m, K N/m
DETECT_RISE = 0.03  #: N
DETECT_WINDOW = 0.04  #: s
DWELL = 0.0  #: s
#: s; the stall stop (simulate.STALL_*): 0, off, the default (it changes the response-force means of
#: the rows it ends); 1 s measured to change no objective and no outcome (docs/studies.md)
STALL_TIME = 0.0
