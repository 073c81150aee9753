"""Steerable E(3)-equivariant GNN (SEGNN, Brandstetter et al. 2022) in flax.linen + e3nn-jax.

A port of ``lagrangebench.models.segnn.SEGNN`` (LagrangeBench 0.2.0, Haiku + jraph + e3nn-jax
0.20.3) onto e3nn-jax 0.21, with the calling convention of :mod:`bench.models.gns`:
``model.apply(params, features, particle_type) -> {"acc": (N, particle_dimension)}``.

Architecture (``norm="none"``, ``embed_msg_features=False``, as the LagrangeBench runner builds it):

- attributes ``A = Irreps.spherical_harmonics(lmax_attributes)`` (``1x0e+1x1o``):
  edge ``a_ij = Y(rel_disp)`` (normalised, "integral"); node ``a_i = Y(mean velocity) +
  mean_{j -> i} a_ij`` with its scalar component set to 1;
- hidden irreps by the weight-balanced rule (``32x0e+32x1o`` for 64 scalar units);
- embedding ``TP(hidden)(node_feats, a_i)``;
- ``num_mp_steps`` unshared layers: message ``m_ij = blocks x TPGate(hidden)([h_j, h_i, rel_disp,
  rel_dist], a_ij)``, ``sum_j m_ij`` at the receiver, update ``(blocks-1) x TPGate(hidden)`` then
  ``TP(hidden)`` on ``([h_i, sum m], a_i)``, residual ``h += update``;
- decoder ``decoder_blocks x TPGate(hidden)(h, a_i)`` then ``TP(output_irreps)(., a_i)``.

2D data are embedded in 3D (z = 0) and the output is cut back to ``acc[:, :2]``.

Deviations from LagrangeBench, on purpose:

- Bound feature (fixes LagrangeBench quirk 7): LagrangeBench pads z = 0 onto the 2D ``bound``
  feature, giving 5 values for ``2x1o`` (6), so SEGNN on a walled 2D set raises. Here ``bound``
  (N, 2k) = ``[x - lo (k walled axes), hi - x (k walled axes)]`` becomes two 3D vectors, the
  lo-distances and the hi-distances, each 0 on the axes without a wall (and on z in 2D): ``2x1o``.
  ``bound_axes`` names the walled axes when k < dim (e.g. LDC3D: walls on x, y, periodic z).
- Node-feature order always follows the irreps (vel, bound, force, vel_mag, one-hot): LagrangeBench
  concatenates vel, vel_mag, bound, force, which disagrees with its own irreps when magnitudes are
  combined with bound/force (second half of quirk 7).
- Padding edges (index N, or anything outside [0, N)) are masked explicitly, in the messages and in
  the segment mean of the edge attributes.
- ``e3nn.tensor_product`` is called with ``filter_ir_out`` = the irreps the following Linear can
  reach. The Linear drops every other irrep anyway (e.g. 1o x 1o -> 1e, 2e), so the result is
  identical; it only skips computing them.
- Parameters are stored in float32 (LagrangeBench's jmp policy) and cast to the input dtype.

Parameter counts on tgv2d inputs (``5x1o``): SEGNN-10-64 365,152 and SEGNN-5-64 188,992 with the
0.2.0 decoder (``decoder_blocks = blocks_per_step = 2``); the LagrangeBench docs' "360K" / "183K"
are exactly 358,944 / 182,784, i.e. the older decoder with ``decoder_blocks=1``.
"""

from __future__ import annotations

import dataclasses
import functools
from math import prod
from typing import Dict, Optional, Sequence, Tuple, Union

import e3nn_jax as e3nn
import jax
import jax.numpy as jnp
from e3nn_jax import Irreps, IrrepsArray
from flax import linen as nn

from bench.models.gns import count_params  # noqa: F401  (re-exported: bench.models.segnn.count_params)

NUM_PARTICLE_TYPES = 9
EDGE_FEATURES_IRREPS = "1x1o+1x0e"  # [rel_disp (3), rel_dist (1)]

IrrepsLike = Union[str, Irreps]


# ---- irreps helpers ------------------------------------------------------------------------------
def node_irreps(
    dim: int,
    n_vels: int = 5,
    has_bound: bool = False,
    has_force: bool = False,
    homogeneous: bool = True,
    *,
    has_magnitudes: bool = False,
    num_particle_types: int = NUM_PARTICLE_TYPES,
) -> str:
    """Irreps of the SEGNN node features, in the order SEGNN concatenates them.

    ``{n_vels}x1o`` velocities [+ ``2x1o`` bound (lo- and hi-distance vectors)] [+ ``1x1o`` force]
    [+ ``{n_vels}x0e`` velocity magnitudes] [+ ``9x0e`` one-hot type unless homogeneous].
    ``dim`` (2 or 3) does not change the irreps: 2D data are embedded in 3D.
    """
    if dim not in (2, 3):
        raise ValueError(f"dim must be 2 or 3, got {dim}")
    parts = [f"{n_vels}x1o"]
    if has_bound:
        parts.append("2x1o")
    if has_force:
        parts.append("1x1o")
    if has_magnitudes:
        parts.append(f"{n_vels}x0e")
    if not homogeneous:
        parts.append(f"{num_particle_types}x0e")
    return "+".join(parts)


def weight_balanced_irreps(scalar_units: int, irreps_right: IrrepsLike, lmax: Optional[int] = None) -> Irreps:
    """LagrangeBench's ``weight_balanced_irreps``: the smallest n such that the tensor product
    ``n x (0e + 1o + ... lmax)`` x ``irreps_right`` -> same left irreps has at least ``scalar_units**2``
    weights, counting ``mul_left**2 * mul_right`` per allowed (l1, l2, l_out) path."""
    irreps_right = Irreps(irreps_right)
    if lmax is None:
        lmax = irreps_right.lmax
    target = scalar_units**2
    n = 0
    while True:
        n += 1
        left = (Irreps.spherical_harmonics(lmax) * n).sort().irreps.simplify()
        tp_weights = sum(
            prod([left[i1].mul ** 2, irreps_right[i2].mul])
            for i1, (_, ir1) in enumerate(left)
            for i2, (_, ir2) in enumerate(irreps_right)
            for _, (_, ir_out) in enumerate(left)
            if ir_out in ir1 * ir2
        )
        if tp_weights >= target:
            return Irreps(left)


# ---- tensor-product layers -----------------------------------------------------------------------
def _uniform(bound: float):
    """``hk.initializers.RandomUniform(-bound, bound)`` (bound 0 -> zeros, used for the biases)."""

    def init(key, shape, dtype=jnp.float32):
        return jax.random.uniform(key, shape, dtype, minval=-bound, maxval=bound)

    return init


def _normal(std: float):
    """``hk.initializers.RandomNormal(std)``, e3nn-jax's default for its Linear (std 0 -> zeros)."""

    def init(key, shape, dtype=jnp.float32):
        return std * jax.random.normal(key, shape, dtype)

    return init


WEIGHT_INITS = {"uniform": _uniform, "normal": _normal}


class O3TensorProduct(nn.Module):
    """``Linear(output_irreps)(tensor_product(x, y))``, as LagrangeBench 0.2.0's ``O3TensorProduct``.

    Full Clebsch-Gordan product ("component" irrep normalisation; inputs regrouped, output sorted
    and regrouped), then an e3nn Linear with path and gradient normalisation "element": path weight
    1, weights ``U(-s, s)`` with ``s = 1/sqrt(fan_in)``, fan_in = summed multiplicity of the inputs
    feeding that output irrep (LagrangeBench's ``uniform_init``), or with ``weight_init="normal"``
    ``N(0, s^2)`` (e3nn's own default, which LagrangeBench's gated layers get: its
    ``O3TensorProductGate`` hands ``init_fn=None`` down to the Linear); biases (init 0) on the ``0e``
    outputs only. Output irreps that the product cannot reach are dropped (e3nn's Linear behaviour).
    """

    output_irreps: IrrepsLike
    biases: bool = True
    param_dtype: jnp.dtype = jnp.float32
    fused: bool = True  # lmax-1 fast path (same parameters, same function); False: the e3nn path
    weight_init: str = "uniform"  # "uniform" U(-s, s) or "normal" N(0, s^2)

    @nn.compact
    def __call__(self, x: Union[IrrepsArray, "EdgeConcat"], y: IrrepsArray) -> IrrepsArray:
        out = Irreps(self.output_irreps)
        concat = x if isinstance(x, EdgeConcat) else None
        if concat is not None:
            # the product's irreps (hence the parameters) from a one-row stand-in of the concatenation
            x = IrrepsArray(concat.irreps, jnp.zeros((1, concat.irreps.dim), y.dtype))
            y_irreps_only = IrrepsArray(y.irreps, jnp.zeros((1, y.irreps.dim), y.dtype))
        # e3nn.haiku.Linear(simplify_irreps_internally=True): regrouped input, simplified output
        # restricted to the input's irreps.
        tp = e3nn.tensor_product(x, y if concat is None else y_irreps_only, filter_ir_out=[ir for _, ir in out])
        tp = tp.remove_zero_chunks().regroup()
        irreps_out = out.simplify().filter(keep=tp.irreps)
        lin = e3nn.FunctionalLinear(
            tp.irreps,
            irreps_out,
            biases=bool(self.biases and "0e" in out),
            path_normalization="element",
            gradient_normalization="element",
        )
        ws = []
        for ins in lin.instructions:
            if ins.i_in == -1:
                name = f"b[{ins.i_out}] {lin.irreps_out[ins.i_out]}"
            else:
                name = f"w[{ins.i_in},{ins.i_out}] {lin.irreps_in[ins.i_in]},{lin.irreps_out[ins.i_out]}"
            w = self.param(name, WEIGHT_INITS[self.weight_init](ins.weight_std), ins.path_shape, self.param_dtype)
            ws.append(w.astype(tp.dtype))

        if self.fused and _fusable(x.irreps, y.irreps, lin):
            if concat is not None:
                return _fused_edge_concat_tp_linear(concat, y, lin, ws)
            return _fused_scalar_vector_tp_linear(x, y, lin, ws)
        if concat is not None:
            x = concat.materialize()
            tp = e3nn.tensor_product(x, y, filter_ir_out=[ir for _, ir in out]).remove_zero_chunks().regroup()
        f = lambda v: lin(ws, v)  # noqa: E731
        for _ in range(tp.ndim - 1):
            f = e3nn.utils.vmap(f)
        return f(tp)


_SCALAR, _VECTOR = e3nn.Irrep("0e"), e3nn.Irrep("1o")


def _fusable(x_irreps: Irreps, y_irreps: Irreps, lin) -> bool:
    """The fast path covers SEGNN with lmax 1: x in {0e, 1o}, y = Y_0 + Y_1 (one 0e, one 1o)."""
    return (
        all(ir in (_SCALAR, _VECTOR) for _, ir in x_irreps)
        and Irreps(y_irreps) == Irreps("1x0e+1x1o")
        and all(ir in (_SCALAR, _VECTOR) for _, ir in lin.irreps_out)
    )


def _fused_scalar_vector_tp_linear(x: IrrepsArray, y: IrrepsArray, lin, ws) -> IrrepsArray:
    """``Linear(tensor_product(x, y))`` for x in {0e, 1o} and y = 0e + 1o, without forming the product.

    Why: the full product holds 2(a+b) scalar and vector channels per edge (a, b = scalar and
    vector multiplicities of x) that the Linear immediately contracts; e3nn builds it with one
    3-operand einsum per path, then regroups (a transpose). Written out with the component-
    normalised Clebsch-Gordan coefficients (0e x 0e, 0e x 1o, 1o x 0e: identity; 1o x 1o -> 0e:
    dot / sqrt 3) the Linear folds into four matmuls on x and elementwise products with y:

        s_out = y0 (x_s W_ss) + (x_v . y_1) W_vs / sqrt 3 + bias
        v_out = y_1 (x_s W_sv) + y0 (x_v W_vv)

    The rows of the e3nn weights are ordered as ``tensor_product`` emits them after regrouping:
    0e = [x_s y0 (a rows), x_v . y1 (b rows)], 1o = [x_s y1 (a rows), x_v y0 (b rows)], so the
    parameters are exactly those of the e3nn path (tests compare both)."""
    xr = x.regroup()
    lead = xr.shape[:-1]
    a = sum(mul for mul, ir in xr.irreps if ir == _SCALAR)
    b = sum(mul for mul, ir in xr.irreps if ir == _VECTOR)
    xs = xr.filter(keep="0e").array  # (..., a)
    xv = xr.filter(keep="1o").array.reshape(lead + (b, 3))
    y0 = y.array[..., :1]
    y1 = y.array[..., 1:4]
    out_s, out_v = None, None
    bias, paths = _weighted_paths(lin, ws, a + b)
    for ir_out, w in paths:
        if ir_out == _SCALAR:  # rows [x_s y0 (a), x_v . y1 (b)]
            term = 0.0
            if a:
                term = y0 * (xs @ w[:a])
            if b:
                term = term + (jnp.einsum("...uc,...c->...u", xv, y1) @ w[a:]) * (1.0 / jnp.sqrt(3.0)).astype(xs.dtype)
            out_s = term
        else:  # rows [x_s y1 (a), x_v y0 (b)]; output (..., w, 3)
            term = 0.0
            if a:
                term = (xs @ w[:a])[..., :, None] * y1[..., None, :]
            if b:
                term = term + jnp.einsum("...uc,uw->...wc", xv, w[a:]) * y0[..., None]
            out_v = term
    return _assemble_outputs(lin, out_s, out_v, bias, lead, xs.dtype)


def _weighted_paths(lin, ws, n_rows: int):
    """(bias or None, [(output irrep, path-weighted W)]) of a Linear's instructions; W has one row
    per input channel (n_rows)."""
    bias, paths = None, []
    for ins, w in zip(lin.instructions, ws):
        if ins.i_in == -1:
            bias = ins.path_weight * w
            continue
        w = ins.path_weight * w
        if w.shape[0] != n_rows:
            raise AssertionError(f"fused tensor product: weight rows {w.shape[0]} != a + b = {n_rows}")
        paths.append((lin.irreps_out[ins.i_out].ir, w))
    return bias, paths


def _assemble_outputs(lin, out_s, out_v, bias, lead: tuple, dtype) -> IrrepsArray:
    """The Linear's output irreps array from its scalar and vector parts (zeros where a part has no
    path), the bias on the scalars."""
    chunks = []
    for mul, ir in lin.irreps_out:
        if ir == _SCALAR:
            s = jnp.zeros(lead + (mul,), dtype) if out_s is None else out_s
            chunks.append(s + bias if bias is not None else s)
        else:
            v = jnp.zeros(lead + (mul, 3), dtype) if out_v is None else out_v
            chunks.append(v.reshape(lead + (mul * 3,)))
    return IrrepsArray(lin.irreps_out, jnp.concatenate(chunks, axis=-1))


@dataclasses.dataclass(frozen=True)
class EdgeConcat:
    """The per-edge concatenation ``[h[senders], h[receivers], edge]`` (of irreps arrays), not built.

    Why: a message's first tensor product is linear in this concatenation, so its Linear can act
    on the node features before they are gathered: N x width x width work instead of E x width x
    width (E ~ 10-20 N), the same function and the same parameters (see
    ``_fused_edge_concat_tp_linear``). Where the fast path does not apply, ``materialize()``
    builds the concatenation."""

    sender: IrrepsArray  # (N, ...) node features taken at the senders
    receiver: IrrepsArray  # (N, ...) node features taken at the receivers
    edge: IrrepsArray  # (E, ...)
    senders: jax.Array
    receivers: jax.Array

    @property
    def irreps(self) -> Irreps:
        return self.sender.irreps + self.receiver.irreps + self.edge.irreps

    def parts(self):
        """(features, gather index or None) in concatenation order."""
        return ((self.sender, self.senders), (self.receiver, self.receivers), (self.edge, None))

    def materialize(self) -> IrrepsArray:
        return e3nn.concatenate(
            [_take(self.sender, self.senders), _take(self.receiver, self.receivers), self.edge], axis=-1
        )


def _fused_edge_concat_tp_linear(x: EdgeConcat, y: IrrepsArray, lin, ws) -> IrrepsArray:
    """``_fused_scalar_vector_tp_linear`` on an ``EdgeConcat``, each part projected where it lives.

    Every output is a sum over the concatenated parts of (that part's rows of W) applied to the
    part, multiplied by y0 or dotted/multiplied with y1 on the edge; the row blocks of W follow
    the regrouped concatenation (a stable sort by irrep: the parts' scalars in part order, then
    their vectors), so each part's own regrouped scalars and vectors meet their rows."""
    parts = []  # (xs (M, a_p), xv (M, b_p, 3), gather index or None)
    for feats, idx in x.parts():
        xr = feats.regroup()
        lead = xr.shape[:-1]
        b_p = sum(mul for mul, ir in xr.irreps if ir == _VECTOR)
        parts.append((xr.filter(keep="0e").array, xr.filter(keep="1o").array.reshape(lead + (b_p, 3)), idx))
    a = sum(p[0].shape[-1] for p in parts)
    b = sum(p[1].shape[-2] for p in parts)
    y0 = y.array[..., :1]
    y1 = y.array[..., 1:4]
    dtype = y.dtype

    def gathered(values, idx):
        return values if idx is None else jnp.take(values, idx, axis=0, mode="clip")

    def projected(w):
        """(sum over parts of x_s W_s, sum over parts of x_v W_v) per edge, W's rows split by part."""
        s_sum, v_sum, row_s, row_v = 0.0, 0.0, 0, a
        for xs, xv, idx in parts:
            if xs.shape[-1]:
                s_sum = s_sum + gathered(xs @ w[row_s : row_s + xs.shape[-1]], idx)
            if xv.shape[-2]:
                v_sum = v_sum + gathered(jnp.einsum("...uc,uw->...wc", xv, w[row_v : row_v + xv.shape[-2]]), idx)
            row_s, row_v = row_s + xs.shape[-1], row_v + xv.shape[-2]
        return s_sum, v_sum

    out_s, out_v = None, None
    n_edges = y.shape[0]
    bias, paths = _weighted_paths(lin, ws, a + b)
    for ir_out, w in paths:
        s_part, v_part = projected(w)  # (E, w_out), (E, w_out, 3)
        if ir_out == _SCALAR:  # s_out = y0 (x_s W_ss) + ((x_v W_vs) . y1) / sqrt 3
            term = 0.0
            if a:
                term = y0 * s_part
            if b:
                term = term + jnp.einsum("...wc,...c->...w", v_part, y1) * (1.0 / jnp.sqrt(3.0)).astype(dtype)
            out_s = term
        else:  # v_out = y1 (x_s W_sv) + y0 (x_v W_vv)
            term = 0.0
            if a:
                term = s_part[..., :, None] * y1[..., None, :]
            if b:
                term = term + v_part * y0[..., None]
            out_v = term
    return _assemble_outputs(lin, out_s, out_v, bias, (n_edges,), dtype)


@functools.lru_cache(maxsize=None)
def _normalized_acts() -> Tuple:
    """silu, sigmoid (and e3nn's default odd act) rescaled to unit second moment under N(0, 1).

    ``e3nn.gate(normalize_act=True)`` recomputes these constants (a 1M-point quadrature) on every
    call, ~70% of the trace time of a SEGNN; they are computed once here."""
    return tuple(e3nn.normalize_function(f) for f in (jax.nn.silu, jax.nn.sigmoid, e3nn.soft_odd))


def gate(x: IrrepsArray) -> IrrepsArray:
    """``e3nn.gate(x, even_act=silu, odd_gate_act=sigmoid)`` with the default sigmoid even gates and
    ``normalize_act=True``; the normalisation constants are cached."""
    silu_n, sigmoid_n, soft_odd_n = _normalized_acts()
    return e3nn.gate(
        x, even_act=silu_n, odd_act=soft_odd_n, even_gate_act=sigmoid_n, odd_gate_act=sigmoid_n, normalize_act=False
    )


class O3TensorProductGate(nn.Module):
    """``O3TensorProduct`` to ``(#non-scalar irreps)x0e + output_irreps`` (regrouped), then
    ``e3nn.gate(even_act=silu, odd_gate_act=sigmoid)`` (even gates: sigmoid; normalised acts). Its
    weights start from N(0, s^2), as LagrangeBench's gated layers (O3TensorProduct's docstring)."""

    output_irreps: IrrepsLike
    biases: bool = True
    param_dtype: jnp.dtype = jnp.float32
    fused: bool = True

    @nn.compact
    def __call__(self, x: IrrepsArray, y: IrrepsArray) -> IrrepsArray:
        out = Irreps(self.output_irreps)
        gates = Irreps(f"{out.num_irreps - out.count('0e')}x0e")
        h = O3TensorProduct(
            (gates + out).regroup(),
            biases=self.biases,
            param_dtype=self.param_dtype,
            fused=self.fused,
            weight_init="normal",
            name="tp",
        )(x, y)
        return gate(h)


def _take(x: IrrepsArray, idx: jax.Array) -> IrrepsArray:
    return IrrepsArray(x.irreps, jnp.take(x.array, idx, axis=0, mode="clip"))


class SEGNNLayer(nn.Module):
    """One message-passing step (``jraph.GraphNetwork`` with steerable message/update functions)."""

    hidden_irreps: IrrepsLike
    blocks: int = 2
    param_dtype: jnp.dtype = jnp.float32
    fused: bool = True
    node_level_messages: bool = True  # the first message product projects node features before the gather

    @nn.compact
    def __call__(self, h, node_attr, edge_attr, edge_extra, senders, receivers, edge_mask):
        n_nodes = h.shape[0]
        # message: m_ij = phi_m([h_j (sender), h_i (receiver), rel_disp, rel_dist]; a_ij)
        msg = EdgeConcat(h, h, edge_extra, senders, receivers)
        if not self.node_level_messages:
            msg = msg.materialize()
        pd, fu = self.param_dtype, self.fused
        for i in range(self.blocks):
            msg = O3TensorProductGate(self.hidden_irreps, param_dtype=pd, fused=fu, name=f"message_{i}")(msg, edge_attr)
        agg = jax.ops.segment_sum(msg.array * edge_mask[:, None], receivers, num_segments=n_nodes)
        agg = IrrepsArray(msg.irreps, agg)
        # update: phi_f([h_i, sum_j m_ij]; a_i), last block linear; residual
        x = e3nn.concatenate([h, agg], axis=-1)
        for i in range(self.blocks - 1):
            x = O3TensorProductGate(self.hidden_irreps, param_dtype=pd, fused=fu, name=f"update_{i}")(x, node_attr)
        x = O3TensorProduct(self.hidden_irreps, param_dtype=pd, fused=fu, name=f"update_{self.blocks - 1}")(
            x, node_attr
        )
        return h + x


# ---- the model -----------------------------------------------------------------------------------
class SEGNN(nn.Module, kw_only=True):
    """SEGNN as in LagrangeBench 0.2.0 (see the module docstring for the deviations).

    ``model.apply(params, features, particle_type) -> {"acc": (N, particle_dimension)}``.
    ``features``: ``vel_hist`` (N, n_vels*dim) time-major, optional ``bound`` (N, 2k), ``force``
    (N, dim), ``vel_mag`` (N, n_vels); ``rel_disp`` (E, dim), ``rel_dist`` (E, 1), ``senders``,
    ``receivers`` (E,) with padding index N. ``node_irreps`` must equal
    ``node_irreps(dim, n_vels, has_bound, has_force, homogeneous_particles, ...)`` for these features.
    """

    node_irreps: IrrepsLike
    output_irreps: IrrepsLike = "1x1o"
    hidden_irreps: Optional[IrrepsLike] = None  # None: weight_balanced_irreps(scalar_units, A, lmax_hidden)
    lmax_attributes: int = 1
    lmax_hidden: int = 1
    scalar_units: int = 64
    num_mp_steps: int = 10
    blocks_per_step: int = 2
    n_vels: int = 5
    velocity_aggregate: str = "avg"
    homogeneous_particles: bool
    particle_dimension: int
    decoder_blocks: Optional[int] = None  # None: blocks_per_step (LagrangeBench 0.2.0); 1 reproduces the docs' counts
    bound_axes: Optional[Tuple[int, ...]] = None  # walled axes of `bound`; None: all `particle_dimension` axes
    num_particle_types: int = NUM_PARTICLE_TYPES
    param_dtype: jnp.dtype = jnp.float32
    fused_tensor_products: bool = True  # lmax-1 fast path; False: e3nn's tensor_product + Linear
    node_level_messages: bool = True  # same function and parameters; False gathers first (for tests, benchmarks)

    def attribute_irreps(self) -> Irreps:
        return Irreps.spherical_harmonics(self.lmax_attributes)

    def resolved_hidden_irreps(self) -> Irreps:
        if self.hidden_irreps is not None:
            return Irreps(self.hidden_irreps)
        return weight_balanced_irreps(self.scalar_units, self.attribute_irreps(), self.lmax_hidden)

    # -- features -> irreps arrays
    def _to_3d(self, v: jax.Array) -> jax.Array:
        """(..., dim) -> (..., 3), zero z in 2D."""
        dim = v.shape[-1]
        if dim == 3:
            return v
        return jnp.concatenate([v, jnp.zeros(v.shape[:-1] + (3 - dim,), v.dtype)], axis=-1)

    def _bound_vectors(self, bound: jax.Array, dim: int) -> jax.Array:
        """(N, 2k) [x-lo (k axes), hi-x (k axes)] -> (N, 6) = [lo-distance vector, hi-distance vector]."""
        n, twok = bound.shape
        if twok % 2:
            raise ValueError(f"bound must hold 2k values (lo then hi distances), got {twok}")
        k = twok // 2
        axes = tuple(range(dim)) if self.bound_axes is None else tuple(int(a) for a in self.bound_axes)
        if len(axes) != k or len(set(axes)) != k or not all(0 <= a < dim for a in axes):
            raise ValueError(f"bound has {k} walled axes; bound_axes={self.bound_axes} (dim {dim}) does not match")
        lo = jnp.zeros((n, 3), bound.dtype).at[:, jnp.asarray(axes)].set(bound[:, :k])
        hi = jnp.zeros((n, 3), bound.dtype).at[:, jnp.asarray(axes)].set(bound[:, k:])
        return jnp.concatenate([lo, hi], axis=-1)

    @nn.compact
    def __call__(self, features: Dict[str, jax.Array], particle_type: jax.Array) -> Dict[str, jax.Array]:
        vel_hist = features["vel_hist"]
        n_nodes = vel_hist.shape[0]
        dim = vel_hist.shape[1] // self.n_vels
        if dim not in (2, 3) or dim * self.n_vels != vel_hist.shape[1] or dim != self.particle_dimension:
            raise ValueError(
                f"vel_hist {vel_hist.shape} does not hold n_vels={self.n_vels} velocities of "
                f"particle_dimension={self.particle_dimension}"
            )
        if self.velocity_aggregate not in ("avg", "last"):
            raise ValueError(f"velocity_aggregate must be 'avg' or 'last', got {self.velocity_aggregate!r}")
        dtype = vel_hist.dtype
        attr_irreps = self.attribute_irreps()
        hidden = self.resolved_hidden_irreps()

        vels = self._to_3d(vel_hist.reshape(n_nodes, self.n_vels, dim))  # (N, n_vels, 3)
        rel_disp = self._to_3d(features["rel_disp"].astype(dtype))  # (E, 3)
        rel_dist = features["rel_dist"].astype(dtype).reshape(-1, 1)
        senders = jnp.asarray(features["senders"], jnp.int32)
        receivers = jnp.asarray(features["receivers"], jnp.int32)
        valid = (senders >= 0) & (senders < n_nodes) & (receivers >= 0) & (receivers < n_nodes)
        edge_mask = valid.astype(dtype)
        receivers_seg = jnp.where(valid, receivers, n_nodes)  # dropped by segment ops (num_segments=N)

        # node features, in the order of `node_irreps(...)`
        parts = [(f"{self.n_vels}x1o", vels.reshape(n_nodes, self.n_vels * 3))]
        if "bound" in features:
            parts.append(("2x1o", self._bound_vectors(features["bound"].astype(dtype), dim)))
        if "force" in features:
            parts.append(("1x1o", self._to_3d(features["force"].astype(dtype))))
        if "vel_mag" in features:
            parts.append((f"{self.n_vels}x0e", features["vel_mag"].astype(dtype).reshape(n_nodes, self.n_vels)))
        if not self.homogeneous_particles:
            onehot = jax.nn.one_hot(jnp.asarray(particle_type, jnp.int32), self.num_particle_types, dtype=dtype)
            parts.append((f"{self.num_particle_types}x0e", onehot))
        irreps_in = Irreps("+".join(p for p, _ in parts))
        if irreps_in != Irreps(self.node_irreps):
            raise ValueError(
                f"features give node irreps {irreps_in}, the model was built for {Irreps(self.node_irreps)}"
            )
        nodes = IrrepsArray(irreps_in, jnp.concatenate([a for _, a in parts], axis=-1))

        # attributes
        edge_attr = e3nn.spherical_harmonics(attr_irreps, rel_disp, normalize=True, normalization="integral")
        if self.n_vels == 1 or self.velocity_aggregate == "last":
            vel = vels[:, -1]
        else:
            vel = vels.mean(axis=1)
        vel_attr = e3nn.spherical_harmonics(attr_irreps, vel, normalize=True, normalization="integral")
        summed = jax.ops.segment_sum(edge_attr.array * edge_mask[:, None], receivers_seg, num_segments=n_nodes)
        count = jax.ops.segment_sum(edge_mask, receivers_seg, num_segments=n_nodes)
        scattered = summed / jnp.maximum(count, 1.0)[:, None]  # jraph.segment_mean
        node_attr = IrrepsArray(attr_irreps, (vel_attr.array + scattered).at[:, 0].set(1.0))
        edge_extra = IrrepsArray(EDGE_FEATURES_IRREPS, jnp.concatenate([rel_disp, rel_dist], axis=-1))

        # embedding, message passing, decoder
        pd, fu = self.param_dtype, self.fused_tensor_products
        h = O3TensorProduct(hidden, param_dtype=pd, fused=fu, name="embedding")(nodes, node_attr)
        for i in range(self.num_mp_steps):
            h = SEGNNLayer(
                hidden,
                self.blocks_per_step,
                param_dtype=pd,
                fused=fu,
                node_level_messages=self.node_level_messages,
                name=f"layer_{i}",
            )(h, node_attr, edge_attr, edge_extra, senders, receivers_seg, edge_mask)
        n_dec = self.blocks_per_step if self.decoder_blocks is None else self.decoder_blocks
        for i in range(n_dec):
            h = O3TensorProductGate(hidden, param_dtype=pd, fused=fu, name=f"readout_{i}")(h, node_attr)
        out = O3TensorProduct(self.output_irreps, param_dtype=pd, fused=fu, name="output")(h, node_attr)
        acc = out.filter(keep="1o")
        if acc.irreps.num_irreps < 1:
            raise ValueError(f"output irreps {out.irreps} hold no 1o vector")
        return {"acc": acc.array[:, :3][:, :dim]}


def segnn_for(
    dim: int,
    *,
    has_bound: bool = False,
    has_force: bool = False,
    homogeneous_particles: bool = True,
    has_magnitudes: bool = False,
    n_vels: int = 5,
    **kwargs,
) -> SEGNN:
    """Convenience: SEGNN with ``node_irreps`` derived from which features are present."""
    irreps = node_irreps(dim, n_vels, has_bound, has_force, homogeneous_particles, has_magnitudes=has_magnitudes)
    return SEGNN(
        node_irreps=irreps,
        n_vels=n_vels,
        homogeneous_particles=homogeneous_particles,
        particle_dimension=dim,
        **kwargs,
    )


__all__: Sequence[str] = (
    "SEGNN",
    "SEGNNLayer",
    "O3TensorProduct",
    "O3TensorProductGate",
    "node_irreps",
    "weight_balanced_irreps",
    "segnn_for",
    "count_params",
)
