"""``swabsim anatomy list | show | build | import`` and ``swabsim clearance``.

Anatomies are named: the analytic test geometries, the shipped ``phantom``, and those built or
imported into ``$SWABSIM_DATA_DIR/anatomies`` (docs/anatomy.md). Coordinates are metres in the
anatomy's clinical frame (origin at the nostril centre, +x posterior parallel to the palate, +z
superior, +y the patient's right).
"""

from __future__ import annotations

import json
from pathlib import Path

from ._common import CLIError, emit, parse_vec3

__all__ = ["register"]


def register(sub) -> None:
    p = sub.add_parser("anatomy", help="list, show, build and import anatomies")
    asub = p.add_subparsers(dest="anatomy_command", required=True, metavar="ACTION")

    q = asub.add_parser("list", help="the anatomies available: analytic, shipped, built and imported")
    q.add_argument("--json", action="store_true", help="print JSON")
    q.set_defaults(func=_list)

    q = asub.add_parser("show", help="an anatomy's metadata (landmarks, ellipses, planes, reached rule)")
    q.add_argument("name")
    q.add_argument("--json", action="store_true", help="print JSON")
    q.set_defaults(func=_show)

    q = asub.add_parser("build", help="generate and store a variant of the parametric phantom")
    q.add_argument(
        "--params",
        required=True,
        metavar="JSON",
        help="phantom parameters (metres) as JSON text or a JSON file, e.g. '{\"septal_deviation\": 0.003}'",
    )
    q.add_argument("--name", required=True, help="name of the new anatomy")
    q.add_argument("--overwrite", action="store_true", help="replace a stored anatomy of that name")
    q.add_argument(
        "--no-fields", action="store_true", help="do not build the collision grid now (lazily later)"
    )
    q.add_argument("--json", action="store_true", help="print JSON")
    q.set_defaults(func=_build)

    q = asub.add_parser(
        "import", help="import an airway surface mesh (STL, OBJ, PLY) or label volume (NIfTI, NRRD)"
    )
    q.add_argument("file", help="the airway surface (the air, not the tissue)")
    q.add_argument("--name", required=True, help="name of the new anatomy")
    q.add_argument(
        "--units",
        choices=["mm", "cm", "m"],
        default=None,
        help="units of the file's coordinates (default: guessed from the size, and recorded)",
    )
    q.add_argument("--scale", type=float, default=1.0, help="extra scale factor after the units (default 1)")
    q.add_argument(
        "--landmarks",
        default=None,
        metavar="JSON",
        help="landmark overrides (JSON text or file) in the file's coordinates and units: nostril, "
        "other_nostril, target, palate_plane, septum_plane, columella, ala",
    )
    q.add_argument(
        "--side", choices=["right", "left"], default="right", help="modelled nostril (default right)"
    )
    q.add_argument(
        "--keep-largest", action="store_true", help="keep only the largest piece of a multi-piece mesh"
    )
    q.add_argument("--voxel-mm", type=float, default=0.5, help="collision grid voxel, mm (default 0.5)")
    q.add_argument(
        "--label",
        default="1",
        help="label volumes (.nii, .nii.gz, .nrrd): the airway's label N, a comma list such as 3,4,5 "
        "(their union), or 'all' for every non-zero voxel (default 1)",
    )
    q.add_argument("--overwrite", action="store_true", help="replace a stored anatomy of that name")
    q.add_argument(
        "--no-fields", action="store_true", help="do not build the collision grid now (lazily later)"
    )
    q.add_argument("--json", action="store_true", help="print JSON")
    q.set_defaults(func=_import)

    q = asub.add_parser("remove", help="delete a built or imported anatomy")
    q.add_argument("name")
    q.set_defaults(func=_remove)

    c = sub.add_parser("clearance", help="clearance of a rigid straight swab from start to end (fcl capsule)")
    c.add_argument("--anatomy", default="phantom", help="anatomy name (default phantom)")
    c.add_argument("--start", required=True, metavar="X,Y,Z", help="tip start point, m")
    c.add_argument("--end", required=True, metavar="X,Y,Z", help="end point (on the target), m")
    c.add_argument("--radius", type=float, default=1e-3, help="swab radius, m (default 0.001)")
    c.add_argument(
        "--stop-short",
        type=float,
        default=None,
        metavar="M",
        help="stop this far before end (default: the anatomy's reached tolerance, 0.002)",
    )
    c.add_argument("--json", action="store_true", help="print JSON")
    c.set_defaults(func=_clearance)


def _get(name: str):
    from ..anatomy import UnknownAnatomyError, get_anatomy

    try:
        return get_anatomy(name)
    except UnknownAnatomyError as exc:
        raise CLIError(str(exc)) from None


def _list(args) -> int:
    from ..anatomy import list_anatomies

    rows = []
    for n in list_anatomies():
        try:
            a = _get(n)
        except Exception as exc:
            rows.append({"name": n, "kind": "unreadable", "provenance": str(exc)})
            continue
        rows.append(
            {
                "name": n,
                "kind": a.metadata.get("kind", "analytic"),
                "side": a.metadata.get("side"),
                "fields": a.field_kinds,
                "has_mesh": a.mesh_path is not None,
                "provenance": a.metadata.get("provenance"),
            }
        )
    text = "\n".join(f"{r['name']:24s} {r['kind']:10s} {r.get('provenance') or ''}" for r in rows)
    emit({"anatomies": rows}, args.json, text)
    return 0


def _show(args) -> int:
    a = _get(args.name)
    meta = {**a.metadata, "fields": a.field_kinds, "default_field": a.default_field, "mesh_path": a.mesh_path}
    meta["mucosa_map"] = a.mucosa_summary()  # per-region thickness and modulus (swabsim.anatomy.mucosa)
    emit(meta, args.json, json.dumps(meta, indent=2, sort_keys=True, default=str))
    return 0


def _result(res, as_json: bool) -> None:
    out = {"name": res.name, "path": str(res.path), "report": res.report, "metadata": res.metadata}
    text = (
        f"stored {res.name!r} in {res.path}\n"
        f"nostril centre (input frame origin) -> target centre {res.metadata['target']['center']}"
    )
    emit(out, as_json, text)


def _build(args) -> int:
    from ..anatomy.importer import ImportRefused, build_phantom

    try:
        res = build_phantom(
            args.params, name=args.name, overwrite=args.overwrite, build_fields=not args.no_fields
        )
    except ImportRefused as exc:
        raise CLIError(str(exc)) from None
    _result(res, args.json)
    return 0


def _import(args) -> int:
    from ..anatomy.importer import ImportRefused, import_mesh

    if not (0.1 <= args.voxel_mm <= 2.0):
        raise CLIError("voxel-mm: must be between 0.1 and 2")
    if not Path(args.file).is_file():
        raise CLIError(f"file: {args.file} does not exist")
    try:
        res = import_mesh(
            args.file,
            name=args.name,
            units=args.units,
            scale=args.scale,
            landmarks=args.landmarks,
            side=args.side,
            keep_largest=args.keep_largest,
            overwrite=args.overwrite,
            voxel=args.voxel_mm * 1e-3,
            build_fields=not args.no_fields,
            reader_options={"label": args.label},
        )
    except ImportRefused as exc:
        raise CLIError(str(exc)) from None
    _result(res, args.json)
    return 0


def _remove(args) -> int:
    from ..anatomy.store import remove_anatomy

    try:
        remove_anatomy(args.name)
    except ValueError as exc:
        raise CLIError(str(exc)) from None
    return 0


def _clearance(args) -> int:
    from ..anatomy import clearance

    start = parse_vec3(args.start, "start")
    end = parse_vec3(args.end, "end")
    if not (0 < args.radius < 0.01):
        raise CLIError("radius: must be in (0, 0.01) m")
    if args.stop_short is not None and not (0 <= args.stop_short < 0.05):
        raise CLIError("stop-short: must be in [0, 0.05) m")
    if sum((a - b) ** 2 for a, b in zip(start, end)) < 1e-12:
        raise CLIError("end: must differ from start")
    a = _get(args.anatomy)
    out = clearance(a, start, end, radius=args.radius, stop_short=args.stop_short)
    verdict = "clear" if out["feasible"] else "collides"
    text = (
        f"{verdict}: clearance {out['clearance_m'] * 1e3:+.3f} mm at {out['closest_at_m'] * 1e3:.1f} mm along "
        f"the line ({out['method']}, {out['time_ms']:.1f} ms)"
    )
    emit(out, args.json, text)
    return 0
