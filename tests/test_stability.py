"""`bench stability`'s extreme configurations: every stated expectation is checked."""

import jax
import pytest

from bench.stability import extreme

jax.config.update("jax_enable_x64", True)


@pytest.mark.parametrize("case", sorted(extreme.CASES))
def test_extreme_configuration_behaves_as_stated(case):
    checks = extreme.CASES[case]()
    assert checks, f"{case} checked nothing"
    for c in checks:
        if c.limitation:
            # a documented limitation: if it starts to hold, the report and the docs must say so
            assert not c.passed, f"{c.case} now holds ({c.observed}); drop its limitation note"
        else:
            assert c.passed, f"{c.case}: expected {c.expected}; observed {c.observed}"


def test_alpha_limit_bisects_to_the_largest_stable_grid_point(monkeypatch):
    from bench.stability import rollouts

    calls = []

    def fake(sim, traj, ptype, n_steps, relax):
        calls.append(relax.alpha)
        return None if relax.alpha <= 0.05 else 17  # stable up to 0.05

    monkeypatch.setattr(rollouts, "diverged_step", fake)
    lim = rollouts.alpha_limit(None, None, None, 10, loops=3)
    grid = rollouts.ALPHA_GRID
    assert lim.alpha_max == max(a for a in grid if a <= 0.05)
    assert len(calls) <= 6 < len(grid)  # bisection, not a sweep
    monkeypatch.setattr(rollouts, "diverged_step", lambda *a: 3)
    assert rollouts.alpha_limit(None, None, None, 10, loops=1).label().startswith("<")


def test_free_running_past_the_truth_needs_resting_walls():
    import numpy as np

    from bench.scenes import FLUID, SOLID_WALL
    from bench.stability.rollouts import extend_with_static_walls

    traj = np.random.default_rng(0).normal(size=(3, 8, 2))
    ptype = np.array([FLUID, FLUID, SOLID_WALL])
    traj[2, :] = [1.0, 2.0]  # a resting wall particle
    out = extend_with_static_walls(traj, ptype, 20)
    assert out.shape == (3, 20, 2) and np.all(out[2] == [1.0, 2.0])
    traj[2, -1] = [1.5, 2.0]  # now it moves at the end
    with pytest.raises(ValueError, match="kinematic particles move"):
        extend_with_static_walls(traj, ptype, 20)
