"""The ``simulate`` job kind: one insertion with its playback trace."""

from __future__ import annotations

import json
from dataclasses import asdict

from .kinds import JobCancelled, JobOutput, check_swab_fits, kind
from .params import SimulateParams
from .paths import describe_path, resolve_path
from .summaries import SimulateSummary
from .trajectory import robot_trajectory

__all__ = [
    "contact_params",
    "controller_params",
    "run_record",
    "run_simulate",
    "simulation_setup",
    "swab_params",
]


def swab_params(p):
    """The swab of any params model with the engine options: the one mapping of the job's names
    (``length``, ``nodes``, ``swab_radius``, ``swab_modulus``) onto :class:`SwabParams`."""
    from ..physics import SwabParams  # here, not at the top: the CLI reads the kind table to build its parser

    return SwabParams(length=p.length, nodes=p.nodes, radius=p.swab_radius, youngs_modulus=p.swab_modulus)


def contact_params(p):
    """The tissue law of any params model with the engine options: the one mapping of the job's
    names (``tissue``, ``contact_scheme``, ``friction``, ``mucosa_modulus``, ``mucosa_thickness``,
    ``relaxation_time``; null = the preset's or the anatomy's) onto :class:`ContactParams`."""
    from ..physics import ContactParams

    return ContactParams.preset(
        p.tissue,
        scheme=p.contact_scheme,
        friction=p.friction,
        mucosa_modulus=p.mucosa_modulus,
        mucosa_thickness=p.mucosa_thickness,
        relaxation_time=p.relaxation_time,
    )


def controller_params(p):
    """The controller of any params model with the engine options: the one mapping of the job's
    names (``controller``, ``speed``, ``ramp_time``, ``force_limit``, ``admittance``,
    ``reference_depth``, ``abort_force``, ``detect_rise``, ``detect_window``, ``dwell``; the
    CONTROLLER_FIELDS of params.py) onto :class:`~swabsim.physics.controllers.Controller`."""
    from ..physics.controllers import Controller

    return Controller(
        kind=p.controller,
        speed=p.speed,
        ramp_time=p.ramp_time,
        force_limit=p.force_limit,
        admittance=tuple(p.admittance),
        reference_depth=p.reference_depth,
        abort_force=p.abort_force,
        detect_rise=p.detect_rise,
        detect_window=p.detect_window,
        dwell=p.dwell,
    )


def run_record(p) -> dict:
    """``{"tissue": ..., "swab": ..., "controller": ...}``: what a job that simulates records in its
    summary (the engine's values after the preset and the overrides)."""
    swab, contact = swab_params(p), contact_params(p)
    tissue = {"law": contact.law, **{k: v for k, v in asdict(contact).items() if k != "law"}}
    tissue.pop("subdiv", None)
    return {
        "tissue": tissue,
        "swab": {
            "radius": swab.radius,
            "youngs_modulus": swab.youngs_modulus,
            "length": swab.length,
            "nodes": swab.nodes,
        },
        "controller": _controller_record(p),
    }


def _controller_record(p) -> dict:
    rec = controller_params(p).record()
    if hasattr(p, "controllers"):  # compare-controllers: several, with these settings
        rec["kind"] = None
        rec["compared"] = list(p.controllers)
    return rec


def simulation_setup(p):
    """(anatomy, field, target, swab, contact) for any params model with the engine options. The
    swab must fit the anatomy's nostril (:func:`~swabsim.studies.kinds.check_swab_fits`)."""
    from ..anatomy import get_anatomy

    anatomy = get_anatomy(p.anatomy)
    check_swab_fits(anatomy, p.swab_radius)
    field = anatomy.field(p.field)
    return anatomy, field, anatomy.target(), swab_params(p), contact_params(p)


@kind(
    "simulate",
    summary=SimulateSummary,
    description="simulate one insertion (Algorithm 1)",
)
def run_simulate(p: SimulateParams, *, progress, cancelled, client=None) -> JobOutput:
    from ..physics import simulate

    anatomy, field, target, swab, contact = simulation_setup(p)
    start, end = resolve_path(anatomy, p, check=p.check_path)
    try:
        res = simulate(
            start,
            end,
            p.force,
            field=field,
            target=target,
            swab=swab,
            contact=contact,
            dt=p.dt,
            max_step_travel=p.max_step_travel,
            time_limit=p.time_limit,
            stall_time=p.stall_time,
            record_trace=True,
            trace_every=p.trace_every,
            progress=lambda f: progress(f, "simulating"),
            should_stop=cancelled,
            controller=controller_params(p),
        )
    except InterruptedError:
        raise JobCancelled("simulate cancelled") from None
    summary = res.to_json()
    summary.update(describe_path(anatomy, start, end) if "columella" in anatomy.metadata else {})
    summary.update(
        {
            "anatomy": p.anatomy,
            "field": p.field or anatomy.default_field,
            "nodes": p.nodes,
            "dt": p.dt,
            "max_step_travel": p.max_step_travel,
            "time_limit": p.time_limit,
            "contact_scheme": p.contact_scheme,
        }
    )
    trace = res.trace
    files = {}
    if trace is not None:
        tj = trace.to_json()
        files["trace.json"] = json.dumps(tj).encode()
        robot = robot_trajectory(
            {**summary, **run_record(p)},
            tj,
            anatomy=p.anatomy,
            frame=anatomy.metadata.get("frame", "anatomy frame"),
        )
        files["trajectory.json"] = json.dumps(robot, indent=1).encode()
    return JobOutput(summary=summary, arrays=trace.to_arrays() if trace is not None else {}, files=files)
