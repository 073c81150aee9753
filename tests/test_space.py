"""`box_space`: the shift wraps periodic axes only and keeps the positions' dtype in both x64 modes."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bench.sph.space import box_space

BOX, PERIODIC = (1.0, 2.0), (True, False)
POSITIONS = np.array([[1.25, 2.5], [-0.25, 0.5]], np.float32)  # beyond the box on both axes


def test_shift_wraps_periodic_axes_and_leaves_walled_ones():
    with jax.enable_x64(True):
        _, shift = box_space(BOX, PERIODIC)
        moved = np.asarray(shift(jnp.asarray(POSITIONS, jnp.float64), jnp.zeros((2, 2), jnp.float64)))
    np.testing.assert_allclose(moved, [[0.25, 2.5], [0.75, 0.5]], rtol=0, atol=1e-12)


@pytest.mark.parametrize("x64_first", [True, False])
def test_a_jitted_shift_keeps_float32_under_x64_and_survives_a_change_of_mode(x64_first):
    """A pool worker or a test may trace the same shift under either x64 mode. A float64 box
    against float32 positions made the modulo float64 under x64 (a float32 rollout turning
    float64), and a modulo traced under one mode would not lower under the other."""
    _, shift = box_space(BOX, PERIODIC)
    jitted = jax.jit(shift)
    r = jnp.asarray(POSITIONS)
    for x64 in (x64_first, not x64_first, x64_first):
        with jax.enable_x64(x64):
            out = jitted(jnp.asarray(POSITIONS), jnp.zeros_like(r))
            eager = shift(jnp.asarray(POSITIONS), jnp.zeros((2, 2), jnp.float32))
        assert out.dtype == jnp.float32 and eager.dtype == jnp.float32, (x64, out.dtype, eager.dtype)
        np.testing.assert_allclose(np.asarray(out), [[0.25, 2.5], [0.75, 0.5]], rtol=0, atol=1e-6)
