"""Test fixtures made by LagrangeBench 0.2.0 itself: tiny trained checkpoints and one input window each.

For every fixture below, with the installed ``lagrangebench`` package only (nothing copied):

1. ``lagrangebench.runner.train_or_infer`` (``mode=train``) trains the model with LagrangeBench's
   own ``Trainer`` for ``STEPS`` steps on a tiny dataset in LagrangeBench format; the runner writes
   ``config.yaml`` into the run folder and ``best/``, and ``Trainer.train`` writes the checkpoints
   with ``lagrangebench.utils.save_haiku`` (validation every ``EVAL_STEPS`` steps; ``best/`` is the
   checkpoint of the lower validation loss).  ``lr_start`` 1e-3 (LagrangeBench's default is 1e-4) so
   that 21 Adam steps move the weights well away from their init; LagrangeBench's defaults
   otherwise: dtype float64 preprocessing, jmp policy float32 for the model, jaxmd_vmap neighbours,
   seed 0.
2. The first validation chunk is read with ``H5Dataset("valid", ...)``; ``case.allocate_eval``
   (eval mode: no noise, neighbours allocated on the most recent input frame) gives the model's
   inputs, the features dict after LagrangeBench's feature transform; the model built by
   ``runner.setup_model`` with the checkpoint's parameters read back by ``utils.load_haiku`` gives
   the output ``acc`` (normalised).  Both go into ``window.npz``, with the positions they came from.

Fixtures (``tests/data/lagrangebench/<name>/``: the run folder as LagrangeBench writes it, its
``best/``, ``window.npz`` and ``dataset_metadata.json``, the metadata LagrangeBench read):

* ``gns_tgv2d``: GNS latent 16, 2 message-passing steps, 2 MLP layers; noise 3e-4.
* ``gns_ldc2d``: GNS latent 16, 2 steps, 3 MLP layers; noise 1e-3, neighbour multiplier 2.0
  (LagrangeBench's ldc_2d configs).  The dataset is a copy of bench's tiny ldc2d whose metadata says
  ``periodic_boundary_conditions: [true, true, true]``, as LagrangeBench's published walled datasets
  do (jax-sph writes it): LagrangeBench then wraps every axis and builds no ``bound`` feature.
* ``segnn_tgv2d``: SEGNN 16 scalar units (hidden 8x0e+8x1o), 2 layers, lmax 1/1, isotropic norm,
  velocity magnitudes on, ``segnn_norm: none``; noise 3e-4.

``window.npz``: ``positions`` (N, isl + 1, dim) float32, the chunk's first frames as stored;
``particle_type`` (N,); ``feat_<key>`` for every feature LagrangeBench built except ``abs_pos``
(= ``positions[:, :isl]``), as float64 / int arrays; ``acc`` (N, dim) float32, the run folder's
model on those features; ``acc_best`` the same with ``best/``; ``stats_{acc,vel}_{mean,std}``
(``case.normalization_stats``, std inflated by the training noise).

Run (the datasets with bench's python, the rest with LagrangeBench's venv, see
``benchmarks/peer_lagrangebench_train.py`` for its install), from the repository root::

    bench datasets generate tgv2d --preset tiny --out /tmp/lbfix/datasets
    bench datasets generate ldc2d --preset tiny --out /tmp/lbfix/datasets
    /work/.venv-lb/bin/python benchmarks/make_lagrangebench_fixture.py \\
        --datasets /tmp/lbfix/datasets/tiny --work /tmp/lbfix/lb --out tests/data/lagrangebench

``check`` mode reads a checkpoint folder back with LagrangeBench (``load_haiku``, the model the
folder's ``config.yaml`` describes) and prints, as JSON, the largest difference between its output
on a fixture's ``window.npz`` features and a given ``acc`` (used to test bench's checkpoint writer)::

    /work/.venv-lb/bin/python benchmarks/make_lagrangebench_fixture.py check \\
        --checkpoint /tmp/written --window tests/data/lagrangebench/gns_tgv2d/window.npz --acc acc.npy
"""

import argparse
import glob
import json
import os
import shutil
import sys

STEPS = 20  # Trainer.train runs steps 0..STEPS: STEPS + 1 updates
EVAL_STEPS = 10  # validation + save_haiku at steps 10 and 20
N_ROLLOUT_STEPS = 5  # validation chunks of isl + 5 frames

FIXTURES = {
    "gns_tgv2d": dict(
        dataset="2D_TGV_*",
        model={"name": "gns", "latent_dim": 16, "num_mp_steps": 2, "num_mlp_layers": 2},
        train={"noise_std": 3e-4},
        neighbors={"multiplier": 1.25},
    ),
    "gns_ldc2d": dict(
        dataset="2D_LDC_*",
        lagrangebench_pbc=True,
        model={"name": "gns", "latent_dim": 16, "num_mp_steps": 2, "num_mlp_layers": 3},
        train={"noise_std": 1e-3},
        neighbors={"multiplier": 2.0},
    ),
    "segnn_tgv2d": dict(
        dataset="2D_TGV_*",
        model={
            "name": "segnn",
            "latent_dim": 16,
            "num_mp_steps": 2,
            "num_mlp_layers": 2,
            "isotropic_norm": True,
            "magnitude_features": True,
            "lmax_attributes": 1,
            "lmax_hidden": 1,
            "segnn_norm": "none",
            "velocity_aggregate": "avg",
        },
        train={"noise_std": 3e-4},
        neighbors={"multiplier": 1.25},
    ),
}


def _dataset_copy(src_root: str, pattern: str, work: str, lagrangebench_pbc: bool) -> str:
    """The dataset folder under work/datasets (relative path, as config.yaml then records it).

    With lagrangebench_pbc the metadata's periodic flags become [true, true, true], as in
    LagrangeBench's published datasets; everything else is bench's dataset unchanged."""
    found = sorted(glob.glob(os.path.join(src_root, pattern)))
    if len(found) != 1:
        sys.exit(
            f"{src_root}: expected one dataset matching {pattern}, found {found}; "
            "generate it with `bench datasets generate <scene> --preset tiny`"
        )
    name = os.path.basename(found[0])
    rel = os.path.join("datasets", name + ("_lbpbc" if lagrangebench_pbc else ""))
    dst = os.path.join(work, rel)
    if not os.path.isdir(dst):
        shutil.copytree(found[0], dst)
        if lagrangebench_pbc:
            path = os.path.join(dst, "metadata.json")
            with open(path) as f:
                meta = json.load(f)
            meta["periodic_boundary_conditions"] = [True, True, True]
            with open(path, "w") as f:
                json.dump(meta, f, indent=2)
    return rel


def _config(name: str, spec: dict, dataset_rel: str):
    from lagrangebench.defaults import defaults
    from omegaconf import OmegaConf

    return OmegaConf.merge(
        defaults,
        {
            "mode": "train",
            "dataset": {"src": dataset_rel},
            "model": spec["model"],
            "train": {**spec["train"], "step_max": STEPS, "num_workers": 0, "optimizer": {"lr_start": 1e-3}},
            "eval": {"n_rollout_steps": N_ROLLOUT_STEPS, "train": {"n_trajs": -1}},
            "logging": {"log_steps": EVAL_STEPS, "eval_steps": EVAL_STEPS, "ckp_dir": "ckp", "run_name": name},
            "neighbors": spec["neighbors"],
        },
    )


def _case_and_model(cfg):
    """case_builder + setup_model exactly as lagrangebench.runner.train_or_infer builds them."""
    import numpy as np
    from lagrangebench.case_setup import case_builder
    from lagrangebench.data import H5Dataset

    data_train = H5Dataset(
        "train",
        cfg.dataset.src,
        input_seq_length=cfg.model.input_seq_length,
        extra_seq_length=cfg.train.pushforward.unrolls[-1],
    )
    meta = data_train.metadata
    bounds = np.array(meta["bounds"])
    case = case_builder(
        box=bounds[:, 1] - bounds[:, 0],
        metadata=meta,
        input_seq_length=cfg.model.input_seq_length,
        cfg_neighbors=cfg.neighbors,
        cfg_model=cfg.model,
        noise_std=cfg.train.noise_std,
        external_force_fn=data_train.external_force_fn,
        dtype=cfg.dtype,
    )
    _, ptype = data_train[0]
    model = _model(
        cfg, meta, ptype.max() == ptype.min(), data_train.external_force_fn is not None, case.normalization_stats
    )
    return case, model, meta


def _model(cfg, meta, homogeneous_particles, has_external_force, normalization_stats=None):
    """runner.setup_model, transformed and under the runner's jmp policy (float32 model)."""
    import haiku as hk
    import jmp
    from lagrangebench.runner import setup_model

    model_fn, MODEL = setup_model(
        cfg,
        metadata=meta,
        homogeneous_particles=homogeneous_particles,
        has_external_force=has_external_force,
        normalization_stats=normalization_stats,
    )
    model = hk.without_apply_rng(hk.transform_with_state(model_fn))
    hk.mixed_precision.set_policy(MODEL, jmp.get_policy("params=float32,compute=float32,output=float32"))
    return model


def _apply(model, folder: str, features: dict, ptype):
    import numpy as np
    from lagrangebench.utils import load_haiku

    params, state, _, _ = load_haiku(folder)
    # the SEGNN's _transform rewrites the features dict in place: give it a copy
    out, _ = model.apply(params, state, (dict(features), ptype))
    return np.asarray(out["acc"])


def make(name: str, spec: dict, datasets: str, work: str, out: str) -> None:
    import jax
    import numpy as np
    from lagrangebench.data import H5Dataset
    from lagrangebench.runner import train_or_infer

    dataset_rel = _dataset_copy(datasets, spec["dataset"], work, spec.get("lagrangebench_pbc", False))
    cfg = _config(name, spec, dataset_rel)
    run_dir = os.path.join(work, "ckp", name)
    shutil.rmtree(run_dir, ignore_errors=True)
    train_or_infer(cfg)  # writes ckp/<name>/{config.yaml, params_*, state_*, opt_state.pkl, metadata_ckp.json, best/}

    case, model, meta = _case_and_model(cfg)
    isl = cfg.model.input_seq_length
    valid = H5Dataset("valid", cfg.dataset.src, input_seq_length=isl, extra_seq_length=cfg.eval.n_rollout_steps)
    pos, ptype = valid[0]  # (N, isl + n_rollout_steps, dim), as stored (float32)
    features, _ = case.allocate_eval((pos[:, :isl], ptype))
    features = {k: np.asarray(v) for k, v in features.items()}
    ptype = np.asarray(ptype)
    acc = _apply(model, run_dir, features, ptype)
    acc_best = _apply(model, os.path.join(run_dir, "best"), features, ptype)
    stats = case.normalization_stats

    dst = os.path.join(out, name)
    shutil.rmtree(dst, ignore_errors=True)
    shutil.copytree(run_dir, dst)
    np.savez_compressed(
        os.path.join(dst, "window.npz"),
        positions=np.asarray(pos[:, : isl + 1]),
        particle_type=ptype,
        acc=acc,
        acc_best=acc_best,
        **{f"feat_{k}": v for k, v in features.items() if k != "abs_pos"},
        **{
            f"stats_{short}_{s}": np.asarray(stats[long][s])
            for short, long in (("acc", "acceleration"), ("vel", "velocity"))
            for s in ("mean", "std")
        },
    )
    with open(os.path.join(dst, "dataset_metadata.json"), "w") as f:
        json.dump(meta, f, indent=2)
    n_edges = int((features["receivers"] < pos.shape[0]).sum())
    print(
        json.dumps(
            {
                "fixture": name,
                "x64": bool(jax.config.jax_enable_x64),
                "particles": int(pos.shape[0]),
                "edges": n_edges,
                "edge_capacity": int(features["receivers"].shape[0]),
                "node_features": {k: list(v.shape) for k, v in features.items()},
                "acc_abs_max": float(np.abs(acc).max()),
            }
        )
    )


def check(checkpoint: str, window: str, acc_path: str) -> None:
    """LagrangeBench reads `checkpoint` (load_haiku; the model of its config.yaml) and runs it on the
    features of a fixture's window.npz, with the dataset metadata stored beside that window."""
    import numpy as np
    from lagrangebench.defaults import defaults
    from omegaconf import OmegaConf

    cfg = OmegaConf.merge(defaults, OmegaConf.load(os.path.join(checkpoint, "config.yaml")))
    if cfg.dtype == "float64":
        import jax

        jax.config.update("jax_enable_x64", True)
    with open(os.path.join(os.path.dirname(window), "dataset_metadata.json")) as f:
        meta = json.load(f)
    w = np.load(window)
    features = {k[len("feat_") :]: w[k] for k in w.files if k.startswith("feat_")}
    ptype = w["particle_type"]
    # the fixtures' datasets have no force.py
    model = _model(cfg, meta, ptype.max() == ptype.min(), has_external_force=False)
    acc = _apply(model, checkpoint, features, ptype)
    ref = np.load(acc_path)
    print(json.dumps({"max_abs_diff": float(np.abs(acc - ref).max()), "acc_abs_max": float(np.abs(acc).max())}))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mode", nargs="?", choices=("make", "check"), default="make")
    ap.add_argument("--datasets", help="folder holding bench's tiny 2D_TGV_* and 2D_LDC_* datasets")
    ap.add_argument("--work", help="scratch folder (dataset copies, LagrangeBench's ckp/)")
    ap.add_argument("--out", help="where the fixtures go (tests/data/lagrangebench)")
    ap.add_argument("--only", nargs="*", choices=sorted(FIXTURES), help="make only these fixtures")
    ap.add_argument("--checkpoint", help="check: a checkpoint folder with config.yaml")
    ap.add_argument("--window", help="check: a fixture's window.npz")
    ap.add_argument("--acc", help="check: .npy of the acc to compare with")
    args = ap.parse_args()
    if args.mode == "check":
        check(os.path.abspath(args.checkpoint), os.path.abspath(args.window), os.path.abspath(args.acc))
        return
    if not (args.datasets and args.work and args.out):
        ap.error("make needs --datasets, --work and --out")
    datasets, work, out = (os.path.abspath(p) for p in (args.datasets, args.work, args.out))
    os.makedirs(os.path.join(work, "datasets"), exist_ok=True)
    os.makedirs(out, exist_ok=True)
    os.chdir(work)  # config.yaml records dataset.src relative to here
    for name in args.only or FIXTURES:
        make(name, FIXTURES[name], datasets, work, out)


if __name__ == "__main__":
    main()
