"""Insertion controllers on the grasp: what drives the base (node 1) along the insertion axis.

The engine's step is z(t + dt) = Phi z(t) + beta F(t) with F held over the step (integrator.py). The
grasp force f_a enters F on the base coordinate x0 (the grasp's position along the axis i), so its
share of the step is f_a u, u = beta[:, 0] (the state response to a unit base force). A controller
chooses f_a for every step from what a robot could measure at the step's start t:

- the grasp's depth x(t) = x0(t) (m, from where the run started) and velocity x0'(t) (encoder);
- the axial force the shaft carries at the clamp, the robot's force sensor (N, compression > 0):

      F_g(t) = -E A s_2(t) / l,

  s_2 the axial displacement of node 2 (node 1 is clamped, s_1 = 0; linear shape functions, so this
  is E A times the strain of the first element). At rest it is the sum of the axial forces on the
  swab (exact for a static load; tested against a wall push); in free air it is the swab's inertia
  and material damping only, about zero once the swab moves steadily.

The three controllers (``Controller.kind``):

``constant-force`` (the default, the paper's): f_a = F, the run's force, every step. Its step is
the engine's precomputed input vector F u, as before the controllers existed (bit for bit; tested).

``velocity``: a speed servo with a force limit. The commanded speed profile is a ramp to ``speed``
over ``ramp_time``, then constant::

      v_c(t) = speed min(1, t / ramp_time)            (v_c = speed when ramp_time = 0)

Each step the servo applies the force that makes the base's end-of-step velocity equal the command,
clamped to the limit F_max (``force_limit``; default the run's force)::

      f_a(t) = clip((v_c(t + dt) - [Phi z(t)]_v - dv(t)) / u_v, -F_max, F_max)
      dv(t)  = x0'(t) - ([Phi z(t - dt)]_v + f_a(t - dt) u_v)          (dv(0) = 0)

where [.]_v is the base velocity entry x0' of the state and u_v = [u]_v (1.16 m/s per N at the
defaults). The contact forces of a step are solved after f_a is chosen (they depend on it), so the
servo takes the velocity the last step's contact forces took away, dv, to act again over this one: in
free air dv = 0 (to rounding) and the end-of-step velocity is the command exactly; against a steady
obstacle the force grows by about v_c / u_v per step until the obstacle gives or the limit holds
it (the behaviour of a stiff velocity servo with integral action). In free air at constant speed
the force is f_a = alpha_x v (the base friction; the swab's own damping acts on deformation rates
only, and a rigid translation has none): tested to rounding.

``admittance``: virtual mass M, damping B and stiffness K (``admittance``) driven by the measured
force, tracking the reference depth x_ref (``reference_depth``; default the line's length plus
REFERENCE_MARGIN = 5 mm: in free air the tip would come to rest 5 mm past the line's end, so the
spring still pushes where the target lies on the back wall, K x 5 mm = 0.1 N at the default K). The
virtual velocity v_a obeys::

      M v_a' + B v_a + K (x - x_ref) = -F_g,

with the grasp's measured depth x in the spring (the robot's encoder, so that the equilibrium is
unique: v_a = 0 and F_g = K (x_ref - x)). Per step, with x and F_g at the step's start and the
damping taken implicitly (stable for any B dt / M)::

      v_a(t + dt) = (M v_a(t) - dt (F_g + K (x - x_ref))) / (M + B dt),

and the velocity servo above tracks v_c = v_a(t + dt) under the same force limit. Against a wall of
series stiffness k (tissue spring and shaft, 1/k = 1/lambda + L/(E A)) met at depth x_c it comes to
rest at x = (K x_ref + k x_c) / (K + k), F_g = K k (x_ref - x_c) / (K + k) (tested).

Every controller aborts when F_g exceeds ``abort_force`` (None: never): the run stops at that step
(the robot stops and withdraws), ``aborted`` is set with ``abort_time_s`` and ``abort_reason``. The
step at which F_g first exceeds the limit ends the run, so the largest F_g of an aborted run exceeds
the limit by at most one step's change of F_g (tested).

Arrival from the force signal alone (``arrival_detected_s``): a step detector on F_g. It fires at
the first step t where the force over the last window w (``detect_window``) has stayed at least
``detect_rise`` above its mean over the window before::

      min_{t - w < s <= t} F_g(s) - mean_{t - 2w < s <= t - w} F_g(s) >= detect_rise     (t >= 2 w)

so a rise that lasts less than w (a contact transient while sliding) does not count, and its delay
is at least w. The tip meeting the nasopharynx's back wall is such a step (the Sci Rep 2025 phantom
study's force impulse); so is a jam anywhere else (a false detection: precision and delay are
study outputs, ``swabsim compare-controllers``). The target patch lies on the back wall and
the engine's arrival (tip within 2 mm of it) comes before the tip touches it, so the run goes on for
``dwell`` seconds after the geometric arrival with the controller on (0: it ends there, as before).
The dwell changes no statistic of the run (they are those at arrival; tested): it feeds only the
force signal, the detector, the abort check and the trace.

Early stop at rest (engine): a row at rest under a constant push in a stationary field is at a
fixed point of the step map. A controller is part of that map, so the rest counter is restarted at
every step where the controller's force or state changed (bitwise); a row whose grasp force and
controller state stayed the same for the rest steps is at a fixed point again, and the early stop
stays correct (a velocity servo saturated at its limit against a jam is the common case; tested
against the same runs without the early stop).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Literal

import numpy as np

from .. import engine_defaults as D

__all__ = [
    "ABORT_REASONS",
    "CONTROLLERS",
    "Controller",
    "controller_table",
]

#: the admittance's default reference depth lies this far past the line's end, m
REFERENCE_MARGIN = 5e-3

#: controller codes of the kernel (Run.ctl[:, C_MODE])
MODE_CONSTANT = 0
MODE_VELOCITY = 1
MODE_ADMITTANCE = 2
CONTROLLERS = {"constant-force": MODE_CONSTANT, "velocity": MODE_VELOCITY, "admittance": MODE_ADMITTANCE}

#: abort codes
ABORT_NONE = 0
ABORT_FORCE = 1
ABORT_REASONS = {ABORT_FORCE: "the axial force at the grasp exceeded the abort force"}

# columns of Run.ctl (per-row parameters, float64)
C_MODE = 0
C_FORCE = 1  #: the run's force F, N
C_SPEED = 2  #: m/s
C_RAMP = 3  #: s
C_LIMIT = 4  #: N
C_MASS = 5  #: kg
C_DAMP = 6  #: N s/m
C_STIFF = 7  #: N/m
C_REF = 8  #: m
C_ABORT = 9  #: N (0: off)
C_RISE = 10  #: N
C_WIN = 11  #: steps
C_DWELL = 12  #: steps
C_EAL = 13  #: E A / l, N/m
N_CTL = 14

# columns of Run.cs (per-row controller state and outputs, float64)
S_FA = 0  #: the grasp force applied over the step, N
S_FG = 1  #: the sensor F_g at the step's start, N
S_DEPTH = 2  #: the grasp depth at the step's start, m
S_VEL = 3  #: the grasp velocity at the step's start, m/s
S_VCMD = 4  #: the commanded end-of-step velocity, m/s (nan: constant force)
S_XCMD = 5  #: the commanded depth at the step's end, m (nan: constant force)
S_VA = 6  #: the admittance's virtual velocity, m/s
S_FMAX = 7  #: largest F_g so far, N
S_ABORT = 8  #: step of the abort (-1: none)
S_DETECT = 9  #: step of the arrival detection (-1: none)
S_ARRIVE = 10  #: step of the geometric arrival when dwelling (-1: not dwelling)
S_VC_NOW = 11  #: the commanded velocity at the step's start, m/s (nan: constant force)
S_XC_NOW = 12  #: the commanded depth at the step's start, m (nan: constant force)
S_VPRED = 13  #: the end-of-step base velocity of the free step with the servo's force, m/s
N_CS = 14

#: columns of Run.snap: the statistics at arrival, restored when the dwell ends
N_SNAP = 13


@dataclass(frozen=True)
class Controller:
    """What drives the grasp (see the module docstring for the equations). SI units.

    ``force_limit`` None: the run's force (so a sweep or an optimisation over forces is one over force
    limits for the velocity and admittance controllers). ``reference_depth`` None: each line's length + REFERENCE_MARGIN.
    ``abort_force`` None: no abort."""

    kind: Literal["constant-force", "velocity", "admittance"] = D.CONTROLLER
    speed: float = D.SPEED  #: m/s, velocity controller
    ramp_time: float = D.RAMP_TIME  #: s, velocity controller's ramp to ``speed``
    force_limit: float | None = None  #: N, the servo's limit (velocity, admittance)
    admittance: tuple[float, float, float] = D.ADMITTANCE  #: M kg, B N s/m, K N/m
    reference_depth: float | None = None  #: m, admittance
    abort_force: float | None = None  #: N
    detect_rise: float = D.DETECT_RISE  #: N, arrival detector
    detect_window: float = D.DETECT_WINDOW  #: s, arrival detector
    dwell: float = D.DWELL  #: s after the geometric arrival

    def __post_init__(self):
        if self.kind not in CONTROLLERS:
            raise ValueError(f"controller: unknown controller {self.kind!r}; known: {', '.join(CONTROLLERS)}")
        object.__setattr__(self, "admittance", tuple(float(v) for v in self.admittance))
        if len(self.admittance) != 3:
            raise ValueError("admittance: expected three values M,B,K (kg, N s/m, N/m)")
        checks = [
            ("speed", self.speed, False),
            ("detect_rise", self.detect_rise, False),
            ("detect_window", self.detect_window, False),
        ]
        checks += [
            (n, v, False) for n, v in zip(("admittance M", "admittance B", "admittance K"), self.admittance)
        ]
        for name in ("force_limit", "reference_depth", "abort_force"):
            if getattr(self, name) is not None:
                checks.append((name, getattr(self, name), False))
        checks += [("ramp_time", self.ramp_time, True), ("dwell", self.dwell, True)]
        for name, v, zero_ok in checks:
            ok = math.isfinite(v) and (v >= 0 if zero_ok else v > 0)
            if not ok:
                raise ValueError(f"{name}: must be finite and {'>=' if zero_ok else '>'} 0, got {v}")

    @property
    def mode(self) -> int:
        return CONTROLLERS[self.kind]

    def record(self) -> dict:
        """The controller as a job records it (JSON)."""
        d = asdict(self)
        d["admittance"] = list(self.admittance)
        return d


def controller_table(
    c: Controller, forces: np.ndarray, lengths: np.ndarray, ea_over_l: float, dt: float
) -> np.ndarray:
    """Run.ctl (B, N_CTL) for B rows: the run's forces (B,) N and line lengths (B,) m."""
    B = len(forces)
    t = np.zeros((B, N_CTL))
    t[:, C_MODE] = c.mode
    t[:, C_FORCE] = forces
    t[:, C_SPEED] = c.speed
    t[:, C_RAMP] = c.ramp_time
    t[:, C_LIMIT] = forces if c.force_limit is None else c.force_limit
    t[:, C_MASS], t[:, C_DAMP], t[:, C_STIFF] = c.admittance
    t[:, C_REF] = lengths + REFERENCE_MARGIN if c.reference_depth is None else c.reference_depth
    t[:, C_ABORT] = 0.0 if c.abort_force is None else c.abort_force
    t[:, C_RISE] = c.detect_rise
    t[:, C_WIN] = max(1, round(c.detect_window / dt))
    t[:, C_DWELL] = round(c.dwell / dt)
    t[:, C_EAL] = ea_over_l
    return t


def new_controller_state(B: int) -> np.ndarray:
    cs = np.zeros((B, N_CS))
    cs[:, S_VCMD] = np.nan
    cs[:, S_XCMD] = np.nan
    cs[:, S_VC_NOW] = np.nan
    cs[:, S_XC_NOW] = np.nan
    cs[:, S_ABORT] = -1.0
    cs[:, S_DETECT] = -1.0
    cs[:, S_ARRIVE] = -1.0
    return cs
