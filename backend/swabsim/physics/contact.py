"""Contact between the swab and the tissue force field (paper eq. 9-11), batched.

Restitution: F_R = lambda * depth * n at each contact sample point (a sphere of radius r around the
centreline), with lambda = E_t A / l_t in N/m (the paper prints E_t / A * l_t; with A = pi r^2 this
is 1e6 * 3.14e-6 / 5e-4 = 6283 N/m). Coulomb friction of magnitude mu |F_R| opposes the tangential
velocity.

Two schemes:

``explicit`` (the paper's): forces from the state at t, held over the step. Only marginally stable
at dt = 1 ms for stiff tissue (the normal spring against the swab's stiff axial modes).

``implicit`` (default): the normal forces are solved so that they equal lambda times the
penetration at the END of the step, predicted linearly through the precomputed step response
(W = G beta_q G^T: displacement of the sample points per unit point force held over dt). Over every
point near tissue this is a linear complementarity problem: with C_kl = n_k . W_kl n_l and d_pred the
end-of-step depth of a free step, f >= 0, g = d_pred - C f, and for each point either f_k = lambda g_k
or f_k = 0 and g_k <= 0. A point that is clear of tissue by its own motion but pushed in by the other
contacts therefore joins the solve. (Solving only for the points with d_pred > 0 let a swab in a tube
bounce between two walls one contact at a time and gain energy: 5-47 J in the bent tube at dt = 1-2 ms,
measured.) Friction uses the predicted end-of-step tangential
velocity and is capped at |v_t| / c_kk (c_kk = t . V_kk t, the velocity response per unit force), so
it can remove, but never reverse, a tangential velocity within a step. The normal forces are then
re-solved with the friction force included in the prediction.

Passages narrower than the swab: a sphere squeezed between two walls touches both, but the field
names only the nearer one, whose side flips as the centre crosses the passage's mid-plane. Every
sphere near tissue therefore also queries the far side of itself (centre + r n); tissue there is a
second constraint on the same point along that probe's normal (see _kernels.probe_mask).

The per-row solve is compiled (:mod:`._kernels`); queries of the field are skipped for points whose
distance lower bound (last queried distance minus twice the displacement since; see fields.py) keeps
them clear of tissue, which does not change the result.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from .. import engine_defaults as D

__all__ = ["QUERY_BUFFER", "TISSUE_LAWS", "ContactParams"]

#: a point whose distance lower bound exceeds r + this cannot touch tissue within one step
#: (it would have to move faster than 1 m/s; the terminal speed at the largest allowed force is 1.25 m/s
#: only with f_a = 1 N, so the engine also adds the largest displacement of the last step)
QUERY_BUFFER = 1e-3


#: tissue laws (presets): ``paper`` the paper's stationary spring field, kept bit for bit;
#: ``mucosa`` a viscoelastic mucosa layer of finite thickness over a stiff support
TISSUE_LAWS = ("paper", "mucosa")

#: defaults of the mucosa law where neither the run nor the anatomy's map says otherwise
MUCOSA_MODULUS = 250e3  #: Pa; nasal mucosa has no published modulus: oral mucosa G ~ 83 kPa (Wakabayashi & Suzuki 2013), E ~ 3G
MUCOSA_THICKNESS = 1e-3  #: m; the anatomy's map gives 0.5-5 mm per region (Saunders et al. 1995)
SUPPORT_MODULUS = 2.7e6  #: Pa; septal cartilage in compression (Griffin et al. 2015); bone is stiffer
RELAXATION_TIME = 1.0  #: s; standard linear solid relaxation time (soft tissue: 0.1-10 s)
RELAXED_FRACTION = 0.5  #: long-term over instantaneous modulus of the standard linear solid
STOP_FRACTION = 0.9  #: the stop: no point of the swab presses deeper than this times its radius (tissue.py)
STOP_MODULUS = 10e9  #: Pa; what answers past the stop: bone (cortical bone 10-20 GPa), over STOP_LENGTH
STOP_LENGTH = 1e-3  #: m
#: m/s: the paper law's stop lets a point found past it (a step's linearisation missed a corner) out this
#: fast; thrown out within one step, its stiffness kicked the swab with tens of kN (measured on real1)
STOP_RECOVERY = 0.1
#: a point deeper than this times the radius is through the wall (escaped): the swab's whole section
#: inside it, its axis at a 2 mm septum's mid-plane (a point a step's linearisation carried just past
#: the stop is let out again, STOP_RECOVERY)
ESCAPE_DEPTH_FRACTION = 2.0
MEMORY_DEPTH_FRACTION = 0.5  #: a face pressed deeper than this times the radius is remembered (face_memory)


@dataclass(frozen=True)
class ContactParams:
    """Tissue contact law. SI units.

    ``law="paper"`` (default): the paper's spring field, lambda = E_t A / l_t, unchanged bit for bit.
    ``law="mucosa"``: a mucosa layer of thickness h and modulus E_m (None: the anatomy's map, or the
    module defaults) over a stiff support; see :mod:`swabsim.physics.tissue`."""

    tissue_modulus: float = 1e6  #: E_t, Pa (paper law)
    base_length: float = 5e-4  #: l_t, m (paper law)
    friction: float = 0.213  #: Coulomb mu
    scheme: Literal["implicit", "explicit"] = D.CONTACT_SCHEME
    stiffness: float | None = None  #: lambda override, N/m (default E_t A / l_t; paper law)
    subdiv: int = 1  #: contact sample points inside each element (besides the nodes)
    law: Literal["paper", "mucosa"] = D.TISSUE  #: tissue law (preset)
    mucosa_modulus: float | None = None  #: E_m, Pa (mucosa law; None: the anatomy's map)
    mucosa_thickness: float | None = None  #: h, m (mucosa law; None: the anatomy's map)
    relaxation_time: float = RELAXATION_TIME  #: tau, s (mucosa law)
    relaxed_fraction: float = RELAXED_FRACTION  #: E_inf / E_0 of the standard linear solid (mucosa law)
    support_modulus: float = SUPPORT_MODULUS  #: Pa, the support under the layer (mucosa law)
    #: the stop at STOP_FRACTION r behind both laws (implicit scheme): no point of the swab goes through a
    #: wall. False: the paper's spring with nothing behind it, penetrable without limit (as published)
    wall_stop: bool = True
    #: a point keeps the wall face it has just left as a second constraint (corners, pockets; see
    #: _kernels.step_post). False: one face per point, as the paper has it
    face_memory: bool = True
    #: mucosa law on the anatomy's map: the stop lies behind the layer, at max(STOP_FRACTION r,
    #: h + l_s) for the map's (capped) thickness h, so that a thick layer (valve, septum) can be
    #: compressed through its thickness and the support; False: at STOP_FRACTION r everywhere
    layer_stop: bool = True

    def __post_init__(self):
        if self.scheme not in ("implicit", "explicit"):
            raise ValueError(f"contact_scheme: must be 'implicit' or 'explicit', got {self.scheme!r}")
        if self.law not in TISSUE_LAWS:
            raise ValueError(f"tissue: must be one of {', '.join(TISSUE_LAWS)}, got {self.law!r}")
        for name in ("tissue_modulus", "base_length", "relaxation_time", "support_modulus"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name}: must be finite and > 0, got {v}")
        for name in ("mucosa_modulus", "mucosa_thickness"):
            v = getattr(self, name)
            if v is not None and not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name}: must be finite and > 0, got {v}")
        if not (np.isfinite(self.relaxed_fraction) and 0 < self.relaxed_fraction <= 1):
            raise ValueError(f"relaxed_fraction: must be in (0, 1], got {self.relaxed_fraction}")
        if not (np.isfinite(self.friction) and self.friction >= 0):
            raise ValueError(f"friction: must be finite and >= 0, got {self.friction}")
        if self.stiffness is not None and not (np.isfinite(self.stiffness) and self.stiffness > 0):
            raise ValueError(f"stiffness: must be finite and > 0, got {self.stiffness}")
        if int(self.subdiv) != self.subdiv or not 0 <= self.subdiv <= 8:
            raise ValueError(f"subdiv: must be an integer in [0, 8], got {self.subdiv}")

    @classmethod
    def preset(cls, name: str, **overrides) -> ContactParams:
        """The ``paper`` or ``mucosa`` law; ``overrides`` set any field (None values are ignored)."""
        if name not in TISSUE_LAWS:
            raise ValueError(f"tissue: must be one of {', '.join(TISSUE_LAWS)}, got {name!r}")
        return cls(law=name, **{k: v for k, v in overrides.items() if v is not None})

    def spring(self, swab_area: float) -> float:
        """lambda, N/m (paper law)."""
        if self.stiffness is not None:
            return float(self.stiffness)
        return self.tissue_modulus * swab_area / self.base_length
