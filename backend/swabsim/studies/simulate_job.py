"""The ``simulate`` job kind: one insertion with its playback trace."""

from __future__ import annotations

import json

from ..physics import ContactParams, SwabParams, simulate
from .params import SimulateParams
from .paths import describe_path, resolve_path
from .runner import JobCancelled, JobOutput, kind

__all__ = ["run_simulate", "simulation_setup"]


def simulation_setup(p):
    """(anatomy, field, target, swab, contact) for any params model with the engine options."""
    from ..anatomy import get_anatomy

    anatomy = get_anatomy(p.anatomy)
    field = anatomy.field(p.field)
    swab = SwabParams(length=p.length, nodes=p.nodes)
    contact = ContactParams(scheme=p.contact_scheme)
    return anatomy, field, anatomy.target(), swab, contact


@kind("simulate")
def run_simulate(p: SimulateParams, *, progress, cancelled, client=None) -> JobOutput:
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
            time_limit=p.time_limit,
            record_trace=True,
            trace_every=p.trace_every,
            progress=lambda f: progress(f, "simulating"),
            should_stop=cancelled,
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
            "time_limit": p.time_limit,
            "contact_scheme": p.contact_scheme,
        }
    )
    trace = res.trace
    return JobOutput(
        summary=summary,
        arrays=trace.to_arrays() if trace is not None else {},
        files={"trace.json": json.dumps(trace.to_json()).encode()} if trace is not None else {},
    )
