"""LagrangeBench 0.2.0 checkpoints (haiku) as parameters of bench's flax GNS and SEGNN, and back.

The format, as ``lagrangebench.utils.save_haiku`` writes it and ``load_haiku`` reads it: a folder with

- ``params_tree.pkl``: the haiku params dict ``{module: {name: array}}`` with every leaf replaced by
  the placeholder 0 (plain dicts and ints);
- ``params_array.npy``: one ``np.save`` record per leaf, appended in ``jax.tree_util`` flattening
  order (sorted keys), not the pickled dict's own order;
- ``state_tree.pkl`` / ``state_array.npy``: the same for the haiku state (empty for GNS and for a
  SEGNN without normalisation);
- ``metadata_ckp.json``: ``{"step", "loss"}`` (the validation loss);
- ``opt_state.pkl``: the optax state, cloudpickled. Never read here: unpickling it needs optax and
  runs whatever the file says, and inference does not need it;
- ``config.yaml``: the merged run config, which the runner writes into the run folder and ``best/``.

``params_tree.pkl`` is unpickled with an unpickler that builds only builtin dicts, lists, tuples and
numbers, so a foreign file cannot run code.

``model_settings`` turns the config into the settings of bench's model. Keys that are
``bench.case.config.CaseConfig`` fields: ``model``, ``latent_size``, ``num_mp_steps``,
``blocks_per_step``, ``input_seq_length``, ``magnitude_features``, ``noise_std``,
``feature_periodicity``; for SEGNN ``lmax_attributes``, ``lmax_hidden``, ``velocity_aggregate``
and ``decoder_blocks`` are its ``segnn_*`` fields (``CASE_CONFIG_FIELDS``). ``isotropic_norm`` is
not a field: bench ties it to the model (SEGNN isotropic, GNS not).

Parameter names (haiku module path / name -> flax path under ``params``):

- GNS: ``gns/~/embed/embeddings`` -> ``Embed_0/embedding``; ``gns/~_encoder/MLP`` (nodes) and
  ``MLP_1`` (edges) -> ``MLP_0``, ``MLP_1``; ``gns/~_processor/MLP_{2s}`` (edge update of step s)
  -> ``EdgeMLP_s`` (its ``linear_0`` is ``EdgeMLP_s/kernel, bias``, ``linear_k`` is
  ``EdgeMLP_s/MLP_0/Dense_{k-1}``), ``MLP_{2s+1}`` (node update) -> ``MLP_{2+s}``;
  ``gns/~_decoder/MLP`` -> ``MLP_{2+steps}``; ``linear_k/{w, b}`` -> ``Dense_k/{kernel, bias}``;
  ``layer_norm[_i]/{scale, offset}`` (the LayerNorm after the MLP of the same index) ->
  ``LayerNorm_0/{scale, bias}``.
- SEGNN: ``segnn/embedding_nodes/~/linear`` -> ``embedding``;
  ``segnn/layer_i/~_message/tp_j/~/linear`` -> ``layer_i/message_j/tp``;
  ``segnn/layer_i/~_update/tp_j/~/linear`` -> ``layer_i/update_j/tp`` (gated blocks) or
  ``layer_i/update_j`` (the last, linear block); ``segnn/readout_j/~/linear`` -> ``readout_j/tp``;
  ``segnn/output/~/linear`` -> ``output``. Inside a module, e3nn's ``w[i,o] A,B`` / ``b[o] B`` are
  matched by the irreps ``A,B`` / ``B``, not by the indices: LagrangeBench's Linear sees the whole
  tensor product (``1e``, ``2e`` included), bench's only the irreps the Linear keeps, so ``i``
  differs (``output``: LagrangeBench ``w[1,0] 16x1o,1x1o``, bench ``w[0,0] 16x1o,1x1o``).
"""

from __future__ import annotations

import builtins
import json
import pickle
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax
import numpy as np
import yaml

from bench.atomic import atomic_folder

PARAMS_TREE, PARAMS_ARRAY = "params_tree.pkl", "params_array.npy"
STATE_TREE, STATE_ARRAY = "state_tree.pkl", "state_array.npy"
METADATA_FILE, LAGRANGEBENCH_CONFIG_FILE, OPT_STATE_FILE = "metadata_ckp.json", "config.yaml", "opt_state.pkl"
BENCH_CHECKPOINT_FILE = "checkpoint.msgpack"  # bench.case.checkpoint.CHECKPOINT_FILE

# lagrangebench.defaults (0.2.0) for the keys model_settings reads; config.yaml is the merged
# config, so these only fill in for a hand-written or older one, as LagrangeBench's own merge would.
LB_MODEL_DEFAULTS = {
    "input_seq_length": 6,
    "num_mp_steps": 10,
    "num_mlp_layers": 2,
    "latent_dim": 128,
    "magnitude_features": False,
    "isotropic_norm": False,
    "lmax_attributes": 1,
    "lmax_hidden": 1,
    "segnn_norm": "none",
    "velocity_aggregate": "avg",
}
LB_NOISE_STD = 3.0e-4
NOT_PORTED = {"egnn": "EGNN", "painn": "PaiNN", "linear": "the linear baseline"}


@dataclass(frozen=True)
class LagrangeBenchCheckpoint:
    folder: Path
    config: dict[str, Any]  # config.yaml of the folder (or of its parent, the run folder)
    params: dict[str, dict[str, np.ndarray]]  # haiku {module: {name: array}}
    state: dict[str, Any]
    step: int
    loss: float | None


# ---- reading -------------------------------------------------------------------------------------
class _BuiltinsUnpickler(pickle.Unpickler):
    """Builds only builtin containers and numbers; any other global (a class, a function) is refused
    before it is looked up, so nothing of the file's choosing runs."""

    ALLOWED = frozenset({"dict", "list", "tuple", "int", "float", "str"})

    def find_class(self, module: str, name: str):
        if module == "builtins" and name in self.ALLOWED:
            return getattr(builtins, name)
        raise pickle.UnpicklingError(f"refusing the global {module}.{name}")


def _fail(path: Path, what: str, fix: str) -> ValueError:
    return ValueError(f"{path}: {what}; {fix}")


def _read_tree(path: Path) -> dict:
    """A placeholder tree: nested dicts with str keys and number leaves."""
    if not path.is_file():
        raise _fail(path, "missing", "a LagrangeBench checkpoint folder (save_haiku) holds it: copy the whole folder")
    try:
        with open(path, "rb") as f:
            tree = _BuiltinsUnpickler(f).load()
    except pickle.UnpicklingError as e:
        raise _fail(
            path,
            f"holds more than builtin dicts and numbers ({e})",
            "LagrangeBench writes plain dicts of 0 placeholders; this file is not one (not unpickled)",
        ) from None
    except Exception as e:  # truncated or not a pickle at all
        raise _fail(
            path, f"not a readable pickle ({type(e).__name__}: {e})", "copy the checkpoint folder again"
        ) from None

    def check(node, where):
        if not isinstance(node, dict):
            raise _fail(
                path,
                f"{where or 'the top level'} is a {type(node).__name__}, not a dict",
                "LagrangeBench writes nested dicts of 0 placeholders",
            )
        for k, v in node.items():
            if not isinstance(k, str):
                raise _fail(path, f"key {k!r} under {where or 'the top level'} is not a string", "not a haiku tree")
            if isinstance(v, dict):
                check(v, f"{where}/{k}" if where else k)
            elif isinstance(v, bool) or not isinstance(v, (int, float)):
                raise _fail(path, f"leaf {where}/{k} is {v!r}, not a number placeholder", "not a save_haiku tree")

    check(tree, "")
    return tree


def _read_pytree(folder: Path, tree_file: str, array_file: str) -> dict:
    """load_pytree: the arrays of array_file, one per leaf, in jax's flattening order of the tree."""
    tree = _read_tree(folder / tree_file)
    leaves, treedef = jax.tree_util.tree_flatten(tree)  # sorted keys: the order save_pytree wrote
    path = folder / array_file
    if not path.is_file():
        raise _fail(path, "missing", f"it holds the arrays of {tree_file}; copy the whole checkpoint folder")
    arrays = []
    with open(path, "rb") as f:
        for i in range(len(leaves)):
            try:
                a = np.load(f, allow_pickle=False)
            except Exception as e:  # EOF, a damaged header, a pickled record
                raise _fail(
                    path,
                    f"array {i + 1} of the {len(leaves)} that {tree_file} names is unreadable "
                    f"({type(e).__name__}: {e})",
                    "the file is truncated or damaged: copy the checkpoint again",
                ) from None
            if not isinstance(a, np.ndarray) or a.dtype.kind not in "fiu":
                raise _fail(path, f"array {i + 1} has dtype {getattr(a, 'dtype', type(a))}", "not a parameter array")
            arrays.append(a)
        if f.read(1):
            raise _fail(
                path,
                f"holds more arrays than the {len(leaves)} leaves of {tree_file}",
                "the two files come from different checkpoints: copy the folder again",
            )
    return jax.tree_util.tree_unflatten(treedef, arrays)


def _not_a_checkpoint(folder: Path) -> ValueError:
    if (folder / BENCH_CHECKPOINT_FILE).is_file():
        return _fail(
            folder,
            f"a bench checkpoint ({BENCH_CHECKPOINT_FILE}), not a LagrangeBench one",
            "load it with bench.case.checkpoint.load_checkpoint",
        )
    inner = sorted(str(p.parent) for p in folder.glob("*/" + PARAMS_TREE)) if folder.is_dir() else []
    hint = (
        f"checkpoints below it: {', '.join(inner)}"
        if inner
        else "pass a run folder or its best/ as LagrangeBench's save_haiku writes them"
    )
    what = "not a folder" if not folder.is_dir() else f"not a LagrangeBench checkpoint (no {PARAMS_TREE})"
    return _fail(folder, what, hint)


def read_checkpoint(folder: str | Path) -> LagrangeBenchCheckpoint:
    """A LagrangeBench checkpoint folder (a run folder or its ``best/``); opt_state.pkl is not read."""
    folder = Path(folder)
    if not (folder / PARAMS_TREE).is_file():
        raise _not_a_checkpoint(folder)
    params = _read_pytree(folder, PARAMS_TREE, PARAMS_ARRAY)
    state = _read_pytree(folder, STATE_TREE, STATE_ARRAY)

    meta_path = folder / METADATA_FILE
    try:
        meta = json.loads(meta_path.read_text())
        step, loss = int(meta["step"]), meta["loss"]
        loss = None if loss is None else float(loss)
    except FileNotFoundError:
        raise _fail(meta_path, "missing", "save_haiku writes it with every checkpoint: copy the whole folder") from None
    except (ValueError, KeyError, TypeError) as e:
        raise _fail(
            meta_path, f"not {{'step': int, 'loss': float}} ({type(e).__name__}: {e})", "copy the checkpoint again"
        ) from None

    for cfg_path in (folder / LAGRANGEBENCH_CONFIG_FILE, folder.parent / LAGRANGEBENCH_CONFIG_FILE):
        if cfg_path.is_file():
            break
    else:
        raise _fail(
            folder,
            f"no {LAGRANGEBENCH_CONFIG_FILE} here or in {folder.parent}",
            "LagrangeBench's runner writes it into the run folder and best/: copy it along",
        )
    try:
        config = yaml.safe_load(cfg_path.read_text())
    except yaml.YAMLError as e:
        raise _fail(cfg_path, f"not valid YAML ({e})", "copy the run's config.yaml again") from None
    if not isinstance(config, dict) or not isinstance(config.get("model"), dict):
        raise _fail(cfg_path, "has no 'model' mapping", "not a LagrangeBench run config")
    return LagrangeBenchCheckpoint(folder, config, params, state, step, loss)


# ---- settings ------------------------------------------------------------------------------------
_READOUT = re.compile(r"^segnn/readout_(\d+)/~/linear$")


def model_settings(config: dict[str, Any], haiku_params: dict | None = None) -> dict[str, Any]:
    """bench's model settings for a LagrangeBench run config (see the module docstring for the keys).

    ``feature_periodicity`` is "lagrangebench": the model saw LagrangeBench's features (every axis
    wrapped as soon as one metadata flag says periodic). ``noise_std`` is the training noise, which
    also inflates the normalisation stds at inference (both codes: sqrt(std^2 + noise_std^2), after
    the isotropic average). SEGNN's ``decoder_blocks`` is the number of ``readout_i`` modules in
    ``haiku_params`` (LagrangeBench 0.2.0 builds ``num_mlp_layers`` of them; its documented 360K
    SEGNN-10-64 had one); without params, 0.2.0's count. Models bench does not have and settings it
    does not support raise ValueError naming them.
    """
    model = {**LB_MODEL_DEFAULTS, **(config.get("model") or {})}
    name = str(model.get("name")).lower()
    if name in NOT_PORTED:
        raise ValueError(
            f"model.name {name!r}: bench has no port of {NOT_PORTED[name]}; it imports gns and segnn checkpoints"
        )
    if name not in ("gns", "segnn"):
        raise ValueError(
            f"model.name {model.get('name')!r} is not a LagrangeBench 0.2.0 model bench imports (gns, segnn)"
        )
    settings = {
        "model": name,
        "latent_size": int(model["latent_dim"]),
        "num_mp_steps": int(model["num_mp_steps"]),
        "blocks_per_step": int(model["num_mlp_layers"]),  # GNS: layers per MLP; SEGNN: blocks per step
        "input_seq_length": int(model["input_seq_length"]),
        "magnitude_features": bool(model["magnitude_features"]),
        "noise_std": float((config.get("train") or {}).get("noise_std", LB_NOISE_STD)),
        "feature_periodicity": "lagrangebench",
        "isotropic_norm": bool(model["isotropic_norm"]),
    }
    if name == "gns":
        return settings
    norm = model["segnn_norm"]
    if norm not in (None, "none"):
        raise ValueError(f"model.segnn_norm {norm!r}: bench's SEGNN has no normalisation layers (only 'none')")
    if model["velocity_aggregate"] not in ("avg", "last"):
        raise ValueError(
            f"model.velocity_aggregate {model['velocity_aggregate']!r}: bench's SEGNN takes 'avg' or 'last'"
        )
    decoder_blocks = settings["blocks_per_step"]
    if haiku_params is not None:
        found = sorted(int(m.group(1)) for m in map(_READOUT.match, haiku_params) if m)
        if found != list(range(len(found))):
            raise ValueError(f"SEGNN readout modules {found} are not readout_0..readout_{len(found) - 1}")
        decoder_blocks = len(found)
    settings.update(
        lmax_attributes=int(model["lmax_attributes"]),
        lmax_hidden=int(model["lmax_hidden"]),
        velocity_aggregate=str(model["velocity_aggregate"]),
        decoder_blocks=decoder_blocks,
    )
    return settings


# model_settings keys -> the fields of bench's model config (bench.case.config.CaseConfig)
CASE_CONFIG_FIELDS = {
    "model": "model",
    "latent_size": "latent_size",
    "num_mp_steps": "num_mp_steps",
    "blocks_per_step": "blocks_per_step",
    "input_seq_length": "input_seq_length",
    "magnitude_features": "magnitude_features",
    "noise_std": "noise_std",
    "feature_periodicity": "feature_periodicity",
    "lmax_attributes": "segnn_lmax_attributes",
    "lmax_hidden": "segnn_lmax_hidden",
    "velocity_aggregate": "segnn_velocity_aggregate",
    "decoder_blocks": "segnn_decoder_blocks",
}


def case_config_fields(settings: dict[str, Any]) -> dict[str, Any]:
    """``model_settings`` as the fields of bench's model config: one record builds the model
    (bench.case.learned_case.build_model), whether it was trained by bench or imported."""
    return {CASE_CONFIG_FIELDS[k]: v for k, v in settings.items() if k in CASE_CONFIG_FIELDS}


# ---- parameter names -----------------------------------------------------------------------------
def _flat(tree: dict, prefix: tuple = ()) -> dict[tuple, Any]:
    out = {}
    for k, v in tree.items():
        if isinstance(v, dict) or hasattr(v, "items"):
            out.update(_flat(dict(v), prefix + (k,)))
        else:
            out[prefix + (k,)] = v
    return out


def _unflat(flat: dict[tuple, Any]) -> dict:
    out: dict = {}
    for path, v in flat.items():
        node = out
        for k in path[:-1]:
            node = node.setdefault(k, {})
        node[path[-1]] = v
    return out


def _hk_index(base: str, i: int) -> str:
    return base if i == 0 else f"{base}_{i}"  # haiku's unique names: MLP, MLP_1, MLP_2, ...


def _gns_names(flax_paths) -> dict[tuple, tuple[str, str]]:
    """flax path -> (haiku module, haiku name) for a bench GNS, from its module counts."""
    steps = len({p[0] for p in flax_paths if p[0].startswith("EdgeMLP_")})
    layers = len({p[1] for p in flax_paths if p[0] == "MLP_0" and p[1].startswith("Dense_")})
    dense = {"kernel": "w", "bias": "b"}
    norm = {"scale": "scale", "bias": "offset"}
    names: dict[tuple, tuple[str, str]] = {("Embed_0", "embedding"): ("gns/~/embed", "embeddings")}

    def mlp(flax_mod: tuple, scope: str, index: int, layer_norm: bool, first_direct: bool = False):
        hk_mlp = f"gns/~_{scope}/{_hk_index('MLP', index)}"
        for k in range(layers):
            if first_direct and k == 0:  # EdgeMLP's first layer: its own kernel/bias
                target = flax_mod[:1]
            elif first_direct:
                target = flax_mod + (f"Dense_{k - 1}",)
            else:
                target = flax_mod + (f"Dense_{k}",)
            for f, h in dense.items():
                names[target + (f,)] = (f"{hk_mlp}/~/linear_{k}", h)
        if layer_norm:
            ln = (flax_mod[:1] if first_direct and layers == 1 else flax_mod) + ("LayerNorm_0",)
            for f, h in norm.items():
                names[ln + (f,)] = (f"gns/~_{scope}/{_hk_index('layer_norm', index)}", h)

    mlp(("MLP_0",), "encoder", 0, True)
    mlp(("MLP_1",), "encoder", 1, True)
    for s in range(steps):
        mlp((f"EdgeMLP_{s}", "MLP_0"), "processor", 2 * s, True, first_direct=True)
        mlp((f"MLP_{2 + s}",), "processor", 2 * s + 1, True)
    mlp((f"MLP_{2 + steps}",), "decoder", 0, False)
    return names


_E3NN_NAME = re.compile(r"^([wb])\[[\d,]+\] (.+)$")
_LAYER = re.compile(r"^layer_(\d+)$")
_BLOCK = re.compile(r"^(message|update)_(\d+)$")
_READOUT_FLAX = re.compile(r"^readout_(\d+)$")


def _segnn_module(mod: tuple[str, ...]) -> str | None:
    """flax module path of a bench SEGNN -> LagrangeBench's haiku module (None: unknown)."""
    if mod == ("embedding",):
        return "segnn/embedding_nodes/~/linear"
    if mod == ("output",):
        return "segnn/output/~/linear"
    if len(mod) == 2 and mod[1] == "tp" and _READOUT_FLAX.match(mod[0]):
        return f"segnn/{mod[0]}/~/linear"
    if len(mod) in (2, 3) and _LAYER.match(mod[0]) and _BLOCK.match(mod[1]) and mod[2:] in ((), ("tp",)):
        kind, j = _BLOCK.match(mod[1]).groups()
        if kind == "message" and mod[2:] == ():  # every message block is gated
            return None
        return f"segnn/{mod[0]}/~_{kind}/tp_{j}/~/linear"
    return None


def _irreps_key(name: str) -> tuple[str, str] | None:
    """e3nn's 'w[i,o] A,B' / 'b[o] B' -> ('w', 'A,B') / ('b', 'B'): the part both versions agree on."""
    m = _E3NN_NAME.match(name)
    return m.groups() if m else None


def _segnn_names(flax_paths, haiku_params: dict) -> dict[tuple, tuple[str, str]]:
    names = {}
    for path in flax_paths:
        module = _segnn_module(path[:-1])
        key = _irreps_key(path[-1])
        if module is None or key is None:
            raise ValueError(f"flax parameter {'/'.join(path)}: no LagrangeBench SEGNN parameter corresponds to it")
        candidates = [n for n in haiku_params.get(module, {}) if _irreps_key(n) == key]
        names[path] = (module, candidates[0] if len(candidates) == 1 else f"{key[0]}[?] {key[1]}")
    return names


def to_flax_params(model_kind: str, haiku_params: dict, template: dict) -> dict:
    """LagrangeBench haiku params -> bench flax params shaped like ``template`` (``model.init``'s
    output, with or without the top-level "params"), float32. Every flax leaf is filled exactly
    once with an array of its shape and every haiku parameter is used; otherwise ValueError
    naming the haiku path or the flax path."""
    if model_kind not in ("gns", "segnn"):
        raise ValueError(f"model kind {model_kind!r}: bench imports gns and segnn checkpoints")
    wrapped = set(template) == {"params"}
    flat_template = _flat(dict(template["params"] if wrapped else template))
    names = _gns_names(flat_template) if model_kind == "gns" else _segnn_names(flat_template, haiku_params)
    flat_haiku = _flat(haiku_params)

    out, used = {}, {}
    for path, like in flat_template.items():
        flax_name = "/".join(path)
        if path not in names:
            raise ValueError(
                f"flax parameter {flax_name}: no LagrangeBench {model_kind.upper()} parameter corresponds to it"
            )
        hk_key = names[path]
        hk_name = "/".join(hk_key)
        if hk_key not in flat_haiku:
            raise ValueError(
                f"LagrangeBench parameter {hk_name} (for flax {flax_name}) is missing from the checkpoint; "
                "it was trained with other model settings than the template's"
            )
        if hk_key in used:
            raise ValueError(f"LagrangeBench parameter {hk_name} would fill both {used[hk_key]} and {flax_name}")
        value = np.asarray(flat_haiku[hk_key])
        if value.shape != tuple(like.shape):
            raise ValueError(
                f"LagrangeBench parameter {hk_name} has shape {value.shape}, flax {flax_name} "
                f"{tuple(like.shape)}: the checkpoint's model settings or features differ from the template's"
            )
        used[hk_key] = flax_name
        out[path] = value.astype(np.float32)
    unused = sorted("/".join(k) for k in flat_haiku if k not in used)
    if unused:
        raise ValueError(
            f"LagrangeBench parameter(s) {', '.join(unused)} have no place in bench's "
            f"{model_kind.upper()}: the checkpoint's model has parts bench's does not build"
        )
    params = _unflat(out)
    return {"params": params} if wrapped else params


# ---- writing -------------------------------------------------------------------------------------
def _lagrangebench_e3nn_names(model, flat: dict[tuple, Any]) -> dict[tuple, str]:
    """For a bench SEGNN: flax path -> the e3nn parameter name LagrangeBench's Linear uses.

    LagrangeBench's Linear indexes its input irreps over the whole tensor product x ⊗ a (regrouped),
    bench's over the irreps its Linear keeps, so the input index i is recomputed from x's irreps."""
    import e3nn_jax as e3nn
    from e3nn_jax import Irreps

    from bench.models.segnn import EDGE_FEATURES_IRREPS

    hidden, attr = model.resolved_hidden_irreps(), model.attribute_irreps()

    def x_irreps(mod: tuple[str, ...]) -> Irreps:
        if mod == ("embedding",):
            return Irreps(model.node_irreps)
        if len(mod) >= 2 and mod[1] == "message_0":
            return hidden + hidden + Irreps(EDGE_FEATURES_IRREPS)
        if len(mod) >= 2 and mod[1] == "update_0":
            return hidden + hidden
        return hidden  # a gate's output irreps are `hidden` again

    names = {}
    for path in flat:
        mod, key = path[:-1], _irreps_key(path[-1])
        if _segnn_module(mod) is None or key is None:
            raise ValueError(f"flax parameter {'/'.join(path)}: not a parameter of bench's SEGNN")
        kind, irreps = key
        tp_irreps = e3nn.tensor_product(x_irreps(mod), attr).regroup()
        out_index = re.match(r"^[wb]\[(?:\d+,)?(\d+)\]", path[-1]).group(1)
        if kind == "b":
            names[path] = f"b[{out_index}] {irreps}"
            continue
        ir_in = Irreps(irreps.split(",")[0])[0].ir
        i_in = [ir for _, ir in tp_irreps].index(ir_in)
        names[path] = f"w[{i_in},{out_index}] {irreps}"
    return names


def write_checkpoint(
    folder: str | Path, model, params: dict, config: dict[str, Any], *, step: int = 0, loss: float | None = None
) -> Path:
    """Write bench flax ``params`` of ``model`` (a bench GNS or SEGNN) as a LagrangeBench checkpoint
    folder that ``lagrangebench.utils.load_haiku`` reads, with ``config`` as its config.yaml.

    ``config`` must describe the same model (checked against ``model``: kind, width, steps, blocks;
    for SEGNN also decoder blocks, input length, lmax and velocity aggregation); opt_state.pkl
    holds a pickled None (LagrangeBench's Trainer then starts a fresh optimiser state when
    resuming). Written atomically."""
    from bench.models.gns import GNS

    kind = "gns" if isinstance(model, GNS) else "segnn"
    settings = model_settings(config)
    width = model.latent_size if kind == "gns" else model.scalar_units
    checks = [
        ("model", kind),
        ("latent_size", width),
        ("num_mp_steps", model.num_mp_steps),
        ("blocks_per_step", model.blocks_per_step),
    ]
    if kind == "segnn":  # LagrangeBench 0.2.0 builds num_mlp_layers readout blocks
        checks += [
            ("decoder_blocks", model.decoder_blocks or model.blocks_per_step),
            ("input_seq_length", model.n_vels + 1),
            ("lmax_attributes", model.lmax_attributes),
            ("lmax_hidden", model.lmax_hidden),
            ("velocity_aggregate", model.velocity_aggregate),
        ]
    for key, value in checks:
        if settings[key] != value:
            raise ValueError(
                f"config gives {key} = {settings[key]!r}, the model has {value!r}: "
                "pass the config of the run these parameters come from"
            )
    flat = _flat(dict(params["params"] if set(params) == {"params"} else params))
    if kind == "gns":
        names = _gns_names(flat)
    else:
        hk_names = _lagrangebench_e3nn_names(model, flat)
        names = {p: (_segnn_module(p[:-1]), hk_names[p]) for p in flat}
    haiku: dict[str, dict[str, np.ndarray]] = {}
    for path, value in flat.items():
        module, name = names[path]
        haiku.setdefault(module, {})[name] = np.asarray(value, np.float32)
    # round trip: the names written must read back onto exactly these parameters
    back = to_flax_params(kind, haiku, dict(_unflat(flat)))
    assert all(np.array_equal(v, np.asarray(flat[p], np.float32)) for p, v in _flat(back).items())

    folder = Path(folder)
    with atomic_folder(folder) as tmp:
        for tree, tree_file, array_file in ((haiku, PARAMS_TREE, PARAMS_ARRAY), ({}, STATE_TREE, STATE_ARRAY)):
            with open(tmp / array_file, "wb") as f:
                for leaf in jax.tree_util.tree_leaves(tree):  # the order load_pytree reads them in
                    np.save(f, leaf, allow_pickle=False)
            with open(tmp / tree_file, "wb") as f:
                pickle.dump(jax.tree_util.tree_map(lambda _: 0, tree), f)
        with open(tmp / OPT_STATE_FILE, "wb") as f:
            pickle.dump(None, f)
        (tmp / METADATA_FILE).write_text(json.dumps({"step": int(step), "loss": loss}))
        (tmp / LAGRANGEBENCH_CONFIG_FILE).write_text(yaml.safe_dump(config, sort_keys=False))
    return folder
