"""Training configurations from experiments/train.yaml: preset x model, then scene overrides."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import yaml

from bench.case.config import MODEL_VARIANTS
from bench.models.registry import ModelNameError, check_model_name, is_builtin
from bench.train.config import TrainConfig

# shipped in the package (a clone also reaches it as experiments/, a link to bench/experiments/)
DEFAULT_SPEC = Path(__file__).resolve().parents[1] / "experiments" / "train.yaml"


class ConfigError(ValueError):
    pass


def load_training_spec(path: str | Path = DEFAULT_SPEC) -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise ConfigError(
            f"{path}: training spec missing; it ships in the package (bench/experiments/): reinstall bench"
        )
    try:
        spec = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: not valid YAML ({e})") from None
    if not isinstance(spec, dict) or "presets" not in spec:
        raise ConfigError(f"{path}: needs a top-level 'presets' mapping")
    return spec


SCHEDULE_KEYS = ("eval_every", "checkpoint_every", "log_every", "lr_decay_steps", "lr_warmup_steps")


def _rescale_schedule(values: dict[str, Any], factor: float) -> dict[str, Any]:
    """A scene's own step_max at a preset whose schedule (pushforward switch steps, evaluation and
    checkpoint intervals, lr decay) was written for the preset's step_max: scale it along, so the
    pushforward stages and validations fall at the same fractions of training."""
    out = dict(values)
    if "pushforward_steps" in out:
        out["pushforward_steps"] = [s if s < 0 else max(1, round(s * factor)) for s in out["pushforward_steps"]]
    for k in SCHEDULE_KEYS:
        if out.get(k):
            out[k] = max(1, round(out[k] * factor))
    return out


def train_config(
    preset: str, model: str, scene: str, spec: dict[str, Any] | None = None, *, steps: int | None = None, **overrides
) -> TrainConfig:
    """The TrainConfig for (preset, model, scene); unknown keys name the file and the fix.

    steps: train that many steps instead of the scene's step_max, with the schedule (learning-rate
    warm-up and decay, pushforward switches, validation, checkpoints) scaled along, as a scene's
    own step_max scales the preset's; a `step_max` override keeps the schedule as it is.

    A researcher's model (`package.module:factory`) trains with its own block of the preset where
    there is one (`presets.<preset>."package.module:factory"`), else with the preset's GNS recipe."""
    spec = load_training_spec() if spec is None else spec
    try:
        check_model_name(model)
    except ModelNameError as e:
        raise ConfigError(str(e)) from None
    try:
        preset_block = spec["presets"][preset]
        recipe = model if is_builtin(model) or model in preset_block else "gns"
        values = dict(preset_block[recipe])
    except KeyError:
        raise ConfigError(f"experiments/train.yaml has no block presets.{preset}.{model}") from None
    base_steps = values.get("step_max")
    variant = overrides.get("variant", values.get("variant", "baseline"))
    if not isinstance(variant, str) or variant not in MODEL_VARIANTS:
        raise ConfigError(
            f"variant {variant!r} is not one of {', '.join(MODEL_VARIANTS)}; pick one (variant: baseline)"
        )
    # scene overrides: global (every preset), then the preset's own `scenes` block; inside a scene's
    # model block, a block named after a variant (`g: {...}`) applies to that variant only
    for block in (spec.get("scenes", {}), preset_block.get("scenes", {})):
        scene_block = dict((block or {}).get(scene, {}) or {})
        scene_model = dict(scene_block.pop(model, {})) if isinstance(scene_block.get(model), dict) else {}
        if recipe != model:  # the GNS recipe's scene settings come with it
            scene_model = {**dict(scene_block.get(recipe) or {}), **scene_model}
        for other in [k for k in scene_block if is_builtin(k) or ":" in k]:
            scene_block.pop(other)
        variant_blocks = {v: scene_model.pop(v) for v in MODEL_VARIANTS if v in scene_model}
        for v, b in variant_blocks.items():
            if not isinstance(b, dict):
                raise ConfigError(
                    f"experiments/train.yaml ({preset}/{scene}/{model}): '{v}' must be a "
                    f"mapping of the {v} variant's own keys, got {b!r}"
                )
        values.update(scene_block)
        values.update(scene_model)
        values.update(variant_blocks.get(variant, {}))
    if preset_block.get("scale_schedule_with_steps") and base_steps and values.get("step_max") != base_steps:
        values = _rescale_schedule(values, values["step_max"] / base_steps)
    if steps is not None:
        own = values.get("step_max")
        if own and isinstance(steps, int) and steps > 0:  # a bad count is TrainConfig's error, naming the fix
            values = _rescale_schedule(values, steps / own)
        values["step_max"] = steps
    values.update(overrides)
    values["model"] = model
    known = {f.name for f in dataclasses.fields(TrainConfig)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ConfigError(
            f"experiments/train.yaml ({preset}/{model}/{scene}): unknown key(s) "
            f"{', '.join(k if k.isidentifier() else repr(k) for k in unknown)}; "
            f"known keys: {', '.join(sorted(known))}"
        )
    return TrainConfig(**values)
