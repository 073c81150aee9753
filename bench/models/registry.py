"""Which flax module a model name builds: the built-in GNS and SEGNN, or a researcher's own model
named `package.module:factory`.

A model factory is a callable `factory(config, inputs) -> flax.linen.Module`:

- `config`: the `bench.case.config.CaseConfig` of the training (latent_size, num_mp_steps,
  blocks_per_step, input_seq_length, ... from experiments/train.yaml);
- `inputs`: a `ModelInputs`, what the features of this dataset hold.

The module is called as `module(features, particle_type) -> {"acc": (N, dim)}`, the normalised
acceleration of every particle (the target's statistics are the dataset's, as for GNS). `features`
is the dict `bench.case.features` builds: node features `vel_hist` (N, (isl - 1) dim), and where the
scene has them `vel_mag` (N, isl - 1), `bound` (N, 2 per walled axis), `force` (N, dim); edge
features `rel_disp` (E, dim) and `rel_dist` (E, 1); `senders` and `receivers` (E,), where padding
edges point at index N. `particle_type` is (N,), padding particles -1.

Optional attributes of the factory: `label` (the name in tables and plots; default: the factory's
`__name__`), `isotropic_statistics` (True: one mean and std for all axes, as SEGNN; default False)
and `version` (part of the training's run key: change it when the model changes, so its runs are
retrained; default "1").
"""

from __future__ import annotations

import importlib
import re
import sys
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, Callable

BUILTIN_MODELS = ("gns", "segnn")
BUILTIN_LABELS = {"gns": "GNS", "segnn": "SEGNN"}
# The version of what a built-in model learns from the same data and recipe (its layers, its
# initialisation), part of a training's run key where it is not "1": a change that moves it
# retrains that model's runs (and re-evaluates them) and keeps the other model's keys.
# segnn "2": the gated tensor products start from N(0, s^2), as LagrangeBench's.
BUILTIN_VERSIONS = {"gns": "1", "segnn": "2"}

_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*:[A-Za-z_][A-Za-z0-9_]*$")


class ModelNameError(ValueError):
    """A model name that names no model; the message says what to write."""


@dataclass(frozen=True)
class ModelInputs:
    """What the model's inputs hold for one dataset."""

    dim: int
    n_velocities: int  # velocities in the history (input_seq_length - 1)
    bound_axes: tuple[int, ...]  # walled axes, each with a `bound` feature pair; () without walls
    has_force: bool  # a `force` node feature (the `_g` variant on a scene with a force)
    has_magnitudes: bool  # a `vel_mag` node feature
    homogeneous_particles: bool  # every particle of the training split is of one type
    receivers_sorted: bool  # the graph's receivers come ascending (segment sums may assume it)


@dataclass(frozen=True)
class ModelEntry:
    name: str  # as written in train.yaml / benchmark.yaml / --model
    label: str
    slug: str  # the name in file and folder names
    factory: Callable[[Any, ModelInputs], Any] | None  # None: a built-in (bench.case.learned_case)
    isotropic_statistics: bool
    version: str

    @property
    def builtin(self) -> bool:
        return self.factory is None


def is_builtin(name: str) -> bool:
    return name in BUILTIN_MODELS


def check_model_name(name: Any) -> None:
    """The name's form, without importing anything: a built-in or `package.module:factory`."""
    if isinstance(name, str) and (is_builtin(name) or _NAME.match(name)):
        return
    raise ModelNameError(
        f"model {name!r} is not a model name; give gns, segnn, or your own as package.module:factory "
        "(a callable (config, inputs) -> flax module; docs/manual.md, 'Your own model')"
    )


def model_slug(name: str) -> str:
    """The model's name in file and folder names (`examples.mpnn:make_model` -> `examples.mpnn-make_model`)."""
    check_model_name(name)
    return name.replace(":", "-")


def _import(module_name: str, name: str):
    try:
        return importlib.import_module(module_name)
    except ModuleNotFoundError as e:
        missing = (e.name or "").split(".")[0]
        # as `python -m` does: a module beside the working directory, for a console-script `bench`
        if missing == module_name.split(".")[0] and str(Path.cwd()) not in sys.path:
            sys.path.append(str(Path.cwd()))
            try:
                return importlib.import_module(module_name)
            except ModuleNotFoundError:
                pass
        raise ModelNameError(
            f"model {name!r}: cannot import {module_name!r} ({e}); put its folder on PYTHONPATH, "
            "run bench from the folder that holds it, or pip install its package"
        ) from None


@lru_cache(maxsize=None)
def resolve_model(name: str) -> ModelEntry:
    """The entry of a model name; a `package.module:factory` is imported here, once."""
    check_model_name(name)
    if is_builtin(name):
        return ModelEntry(name, BUILTIN_LABELS[name], name, None, name == "segnn", BUILTIN_VERSIONS[name])
    module_name, attr = name.split(":")
    module = _import(module_name, name)
    factory = getattr(module, attr, None)
    if factory is None or not callable(factory):
        raise ModelNameError(
            f"model {name!r}: {module_name} has no callable {attr!r}; define {attr}(config, inputs) -> flax module "
            f"in {getattr(module, '__file__', module_name)}"
        )
    label = getattr(factory, "label", None) or getattr(factory, "__name__", attr)
    version = str(getattr(factory, "version", "1"))
    if not isinstance(label, str) or label in BUILTIN_LABELS.values():
        raise ModelNameError(
            f"model {name!r}: its label {label!r} must be a string other than {', '.join(BUILTIN_LABELS.values())}; "
            f"set {attr}.label"
        )
    return ModelEntry(
        name, label, model_slug(name), factory, bool(getattr(factory, "isotropic_statistics", False)), version
    )


def model_label(name: str) -> str:
    """The model's name in tables and plots: GNS, SEGNN, or the factory's label."""
    return resolve_model(name).label
