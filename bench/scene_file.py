"""The scene file: a YAML description of a scene (geometry, flow, presets), read and checked into
the fields of `bench.scenes.Scene`. The seven built-in scenes are such files
(bench/experiments/scenes/, reached from a clone as experiments/scenes/); docs/scenes.md is the
format in full.

A bad file gets one line that names the file, the key and the fix (`SceneFileError`).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import yaml

TOP_KEYS = {"name", "case", "dim", "geometry", "flow", "frame_dt", "presets"}
GEOMETRY_KEYS = {"reference_length", "tank", "walls", "fluid", "lid_velocity", "obstacles"}
OBSTACLE_KINDS = ("disc", "box")  # a disc (2D: centre, radius) or an axis-aligned box (lo, hi corners)
FLOW_KEYS = {
    "initial_velocity",
    "viscosity",
    "u_ref",
    "u_max_factor",
    "c_ref_factor",
    "p_bg_factor",
    "relax_p_bg_factor",
    "density_evolution",
    "artificial_alpha",
    "free_surface",
    "tensile_correction",
    "density_diffusion",
    "particle_shifting",
    "bulk_summation",
    "force",
}
FORCE_KINDS = ("rpf_step", "gravity", "constant")  # bench.scenes.FORCE_FUNCTIONS
INITIAL_VELOCITIES = ("zero", "taylor_green")  # bench.scene_setup.initial_velocity
AXES = "xyz"
# a preset's keys, in Preset's field order
PRESET_KEYS = ("cells", "write_every", "trajectories", "frames", "skip_frames", "relax_steps", "rollout_steps")
PRESET_MINIMUM = {"cells": 1, "write_every": 1, "trajectories": 1, "frames": 2, "skip_frames": 0, "relax_steps": 0}
# the flow keys a preset may set for itself (`scheme:`): the solver's regularisation, not the physics
SCHEME_KEYS = ("tensile_correction", "density_diffusion", "particle_shifting", "bulk_summation")


class SceneFileError(ValueError):
    """A scene file that cannot describe a scene; the message names the file, the key and the fix."""


def _fail(where: str, key: str, problem: str, fix: str) -> None:
    raise SceneFileError(f"{where}: {key} {problem}; {fix}")


def _mapping(where: str, key: str, value: Any, allowed: set[str]) -> dict[str, Any]:
    if not isinstance(value, dict):
        _fail(where, key, f"must be a mapping, got {value!r}", f"write {key}: {{...}} (docs/scenes.md)")
    unknown = sorted(set(value) - allowed, key=str)
    if unknown:
        _fail(where, f"{key}.{unknown[0]}", "is not a key of the format", f"use one of {', '.join(sorted(allowed))}")
    return value


def _number(where: str, key: str, value: Any, *, positive: bool = False, minimum: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        _fail(where, key, f"must be a finite number, got {value!r}", "give a number")
    if positive and value <= 0:
        _fail(where, key, f"must be > 0, got {value!r}", "give a positive number")
    if minimum is not None and value < minimum:
        _fail(where, key, f"must be >= {minimum:g}, got {value!r}", f"give at least {minimum:g}")
    return float(value)


def _integer(where: str, key: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        _fail(where, key, f"must be an integer, got {value!r}", "give a whole number")
    if value < minimum:
        _fail(where, key, f"must be >= {minimum}, got {value!r}", f"give at least {minimum}")
    return int(value)


def _bool(where: str, key: str, value: Any) -> bool:
    if not isinstance(value, bool):
        _fail(where, key, f"must be true or false, got {value!r}", "write true or false")
    return value


def _vector(where: str, key: str, value: Any, dim: int, *, positive: bool = False) -> tuple[float, ...]:
    if not isinstance(value, (list, tuple)) or len(value) != dim:
        _fail(where, key, f"must list {dim} numbers (one per axis), got {value!r}", f"write [{', '.join(AXES[:dim])}]")
    return tuple(_number(where, f"{key}[{i}]", v, positive=positive) for i, v in enumerate(value))


def _obstacles(where: str, items: Any, dim: int, tank: tuple[float, ...]) -> tuple:
    """("disc", centre, radius) and ("box", lo, hi) in the tank's frame (its low corner at 0)."""
    if not isinstance(items, (list, tuple)):
        _fail(where, "geometry.obstacles", f"must be a list, got {items!r}", "write obstacles: [{disc: {...}}]")
    out = []
    for k, item in enumerate(items):
        key = f"geometry.obstacles[{k}]"
        if not isinstance(item, dict) or len(item) != 1 or next(iter(item)) not in OBSTACLE_KINDS:
            _fail(
                where, key, f"is {item!r}", "write {disc: {center: [x, y], radius: r}} or {box: {lo: [...], hi: [...]}}"
            )
        kind, spec = next(iter(item.items()))
        if kind == "disc":
            if dim != 2:
                _fail(where, key, "is a disc in a 3D scene", "use a box, or a 2D scene")
            spec = _mapping(where, f"{key}.disc", spec, {"center", "radius"})
            center = _vector(where, f"{key}.disc.center", spec.get("center"), dim)
            radius = _number(where, f"{key}.disc.radius", spec.get("radius"), positive=True)
            if any(c - radius < 0 or c + radius > t for c, t in zip(center, tank)):
                _fail(where, key, "does not fit inside the tank", "move its centre or shrink its radius")
            out.append(("disc", center, radius))
        else:
            spec = _mapping(where, f"{key}.box", spec, {"lo", "hi"})
            lo = _vector(where, f"{key}.box.lo", spec.get("lo"), dim)
            hi = _vector(where, f"{key}.box.hi", spec.get("hi"), dim)
            if any(a >= b for a, b in zip(lo, hi)) or any(a < 0 or b > t for a, b, t in zip(lo, hi, tank)):
                _fail(where, key, "must have lo < hi on every axis, inside the tank", "fix its corners")
            out.append(("box", lo, hi))
    return tuple(out)


def _scheme_value(where: str, key: str, name: str, value: Any) -> float | bool:
    return _bool(where, key, value) if name == "bulk_summation" else _number(where, key, value, minimum=0)


def _check_scheme(where: str, prefix: str, scheme: dict[str, Any], density_evolution: bool) -> None:
    """The options that act on the carried density need the continuity equation."""
    if scheme.get("bulk_summation") and not density_evolution:
        _fail(
            where,
            f"{prefix}.bulk_summation",
            "keeps the continuity density at the free surface, and flow.density_evolution is false",
            "set flow.density_evolution: true, or leave bulk_summation out (the summation density is used everywhere)",
        )
    if scheme.get("density_diffusion") and not density_evolution:
        _fail(
            where,
            f"{prefix}.density_diffusion",
            "smooths the density the continuity equation carries, and flow.density_evolution is false",
            "set flow.density_evolution: true, or leave density_diffusion out",
        )


def scene_fields(doc: Any, where: str = "scene file") -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    """The checked fields of a `Scene` (without its presets) and each preset's `Preset` fields."""
    doc = _mapping(where, "the file", doc, TOP_KEYS) if isinstance(doc, dict) else doc
    if not isinstance(doc, dict):
        _fail(where, "the file", f"must be a mapping of {', '.join(sorted(TOP_KEYS))}", "see docs/scenes.md")
    missing = [k for k in ("name", "case", "dim", "geometry", "flow", "frame_dt", "presets") if k not in doc]
    if missing:
        _fail(where, missing[0], "is missing", "add it (docs/scenes.md lists every key)")
    name = doc["name"]
    if not isinstance(name, str) or not name.isidentifier() or name != name.lower():
        _fail(where, "name", f"must be a lower-case identifier, got {name!r}", "e.g. name: channel2d")
    case = doc["case"]
    if not isinstance(case, str) or not case.isidentifier() or case != case.upper():
        _fail(where, "case", f"must be an upper-case word, got {case!r}", "e.g. case: LDC (the metadata's 'case')")
    dim = doc["dim"]
    if dim not in (2, 3) or isinstance(dim, bool):
        _fail(where, "dim", f"must be 2 or 3, got {dim!r}", "write dim: 2 or dim: 3")

    geo = _mapping(where, "geometry", doc["geometry"], GEOMETRY_KEYS)
    for key in ("reference_length", "tank", "walls", "fluid"):
        if key not in geo:
            _fail(where, f"geometry.{key}", "is missing", "add it (docs/scenes.md)")
    tank = _vector(where, "geometry.tank", geo["tank"], dim, positive=True)
    fluid = _vector(where, "geometry.fluid", geo["fluid"], dim, positive=True)
    walls = geo["walls"]
    if not isinstance(walls, (list, tuple)) or any(a not in AXES[:dim] for a in walls) or len(set(walls)) != len(walls):
        _fail(
            where,
            "geometry.walls",
            f"must list walled axes among {list(AXES[:dim])}, each once, got {walls!r}",
            "e.g. walls: [x, y]; [] for a fully periodic box",
        )
    walled_axes = tuple(a in walls for a in AXES[:dim])
    if any(f > t * (1 + 1e-12) for f, t in zip(fluid, tank)):
        _fail(where, "geometry.fluid", f"{list(fluid)} does not fit the tank {list(tank)}", "make it at most the tank")
    lid = geo.get("lid_velocity")
    if lid is not None:
        lid = _vector(where, "geometry.lid_velocity", lid, dim)
        if not walled_axes[1]:
            _fail(where, "geometry.lid_velocity", "needs walls on y (the lid is the top wall)", "add y to walls")

    obstacles = _obstacles(where, geo.get("obstacles") or [], dim, tank)

    flow = _mapping(where, "flow", doc["flow"], FLOW_KEYS)
    for key in ("viscosity", "u_ref"):
        if key not in flow:
            _fail(where, f"flow.{key}", "is missing", "add it (docs/scenes.md)")
    initial = flow.get("initial_velocity", "zero")
    if initial not in INITIAL_VELOCITIES:
        _fail(where, "flow.initial_velocity", f"is {initial!r}", f"use one of {', '.join(INITIAL_VELOCITIES)}")
    force, magnitude, direction = None, 0.0, None
    if flow.get("force") is not None:
        f = _mapping(where, "flow.force", flow["force"], {"kind", "magnitude", "direction"})
        if f.get("kind") not in FORCE_KINDS:
            _fail(where, "flow.force.kind", f"is {f.get('kind')!r}", f"use one of {', '.join(FORCE_KINDS)}")
        force = f["kind"]
        magnitude = _number(where, "flow.force.magnitude", f.get("magnitude", 1.0), positive=True)
        if force == "gravity" and not walled_axes[1]:
            _fail(where, "flow.force", "gravity needs walls on y (a floor)", "add y to geometry.walls")
        if force == "constant":
            if "direction" not in f:
                _fail(
                    where,
                    "flow.force.direction",
                    "is missing",
                    f"give the force's direction, e.g. [1.0{', 0.0' * (dim - 1)}]",
                )
            d = _vector(where, "flow.force.direction", f["direction"], dim)
            norm = math.sqrt(sum(x * x for x in d))
            if norm == 0:
                _fail(where, "flow.force.direction", "is zero", "give a direction, e.g. [1.0, 0.0]")
            direction = tuple(x / norm for x in d)
        elif "direction" in f:
            _fail(where, "flow.force.direction", f"is fixed by kind {force}", "leave it out, or use kind: constant")
    fields = {
        "name": name,
        "case": case,
        "dim": dim,
        "reference_length": _number(where, "geometry.reference_length", geo["reference_length"], positive=True),
        "fluid_size": fluid,
        "tank_size": tank,
        "walled_axes": walled_axes,
        "frame_dt": _number(where, "frame_dt", doc["frame_dt"], positive=True),
        "viscosity": _number(where, "flow.viscosity", flow["viscosity"], minimum=0),
        "u_ref": _number(where, "flow.u_ref", flow["u_ref"], positive=True),
        "p_bg_factor": _number(where, "flow.p_bg_factor", flow.get("p_bg_factor", 0.0), minimum=0),
        "relax_p_bg_factor": _number(where, "flow.relax_p_bg_factor", flow.get("relax_p_bg_factor", 0.0), minimum=0),
        "density_evolution": _bool(where, "flow.density_evolution", flow.get("density_evolution", False)),
        "artificial_alpha": _number(where, "flow.artificial_alpha", flow.get("artificial_alpha", 0.0), minimum=0),
        "g_ext_magnitude": magnitude,
        "force": force,
        "lid_velocity": lid,
        "free_surface": _bool(where, "flow.free_surface", flow.get("free_surface", False)),
        **{
            k: _scheme_value(where, f"flow.{k}", k, flow.get(k, False if k == "bulk_summation" else 0.0))
            for k in SCHEME_KEYS
        },
        "c_ref_factor": _number(where, "flow.c_ref_factor", flow.get("c_ref_factor", 10.0), positive=True),
        "u_max_factor": _number(where, "flow.u_max_factor", flow.get("u_max_factor", 1.0), positive=True),
        "initial_velocity": initial,
        "obstacles": obstacles,
        "force_direction": direction,
    }
    _check_scheme(where, "flow", fields, fields["density_evolution"])
    presets = doc["presets"]
    if not isinstance(presets, dict):
        _fail(where, "presets", f"must be a mapping of preset names, got {presets!r}", "write presets: {tiny: {...}}")
    if not presets:
        _fail(where, "presets", "is empty", "give at least one preset, e.g. tiny: {cells: 10, ...}")
    out = {}
    for preset, block in presets.items():
        key = f"presets.{preset}"
        block = _mapping(where, key, block, set(PRESET_KEYS) | {"scheme"})
        missing = [k for k in PRESET_KEYS if k not in block]
        if missing:
            _fail(where, f"{key}.{missing[0]}", "is missing", f"a preset gives {', '.join(PRESET_KEYS)}")
        out[str(preset)] = {k: _integer(where, f"{key}.{k}", block[k], PRESET_MINIMUM.get(k, 1)) for k in PRESET_KEYS}
        out[str(preset)]["scheme"] = _preset_scheme(where, f"{key}.scheme", block.get("scheme"), fields)
    return fields, out


def _preset_scheme(where: str, key: str, block: Any, fields: dict[str, Any]) -> tuple[tuple[str, Any], ...]:
    """A preset's own regularisation (`scheme: {particle_shifting: 0.5}`), as sorted (key, value)
    pairs: the flow's value for every key it leaves out."""
    if block is None:
        return ()
    block = _mapping(where, key, block, set(SCHEME_KEYS))
    scheme = {k: _scheme_value(where, f"{key}.{k}", k, v) for k, v in block.items()}
    _check_scheme(where, key, scheme, fields["density_evolution"])
    return tuple(sorted(scheme.items()))


def read_scene_doc(path: str | Path) -> Any:
    """A scene file parsed (not yet checked); a missing or unreadable file says so."""
    path = Path(path)
    if not path.is_file():
        raise SceneFileError(f"{path}: no such scene file; give a path to a .yaml scene file or a scene name")
    try:
        doc = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise SceneFileError(f"{path}: not valid YAML ({' '.join(str(e).split())}); fix the syntax") from None
    return doc
