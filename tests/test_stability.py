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


def test_stability_report_flags_limitations_and_missing_tuning(tmp_path):
    from bench.stability.report import figure, markdown

    scene = {
        "scene": "tgv2d",
        "n_steps": 10,
        "tuned": None,
        "baseline_diverged_at": 7,
        "alpha_limits": [{"loops": n, "alpha_max": None, "label": "< 0.001", "margin": None} for n in (1, 3, 5, 10)],
        "long": {
            "baseline": {"n_steps": 30, "n_true": 10, "diverged_at": 12, "reason": "rho-MAE > 0.1"},
            "relaxed": {"n_steps": 30, "n_true": 10, "diverged_at": None, "reason": "stable"},
            "relaxed_with": {"loops": 3, "alpha": 0.01, "beta": 0.0},
        },
        # no gap at the last step: the rollout diverged before it (stored as null)
        "precision": {"gap_dx_at": {0: 1e-6, 9: None}, "metric_rel_diff": {"mse": 1e-5}, "relax_only_gap_dx": None},
    }
    stiff = [
        {
            "c0_over_u_ref": 10.0,
            "viscosity": 0.01,
            "dt": 1e-3,
            "dt_limit": 1e-3,
            "binding": "convective",
            "steps": 5,
            "above_limit_refused": True,
            "max_density_deviation": 0.03,
            "mean_density_deviation": 0.01,
            "in_band": False,
            "energy_rel_error_end": -0.2,
            "wall_s": 1.0,
        }
    ]
    checks = [
        {"case": "a", "expected": "x", "observed": "y", "passed": False, "limitation": "why"},
        {"case": "b", "expected": "x", "observed": "y", "passed": False, "limitation": ""},
    ]
    md = markdown({"preset": "tiny", "wall_s": 60.0, "scenes": [scene], "stiff": stiff, "extreme": checks})
    # the records hold 0-based indices into the steps; the report gives rollout steps
    assert "| tgv2d | 10 | 8 | < 0.001" in md and "no tuning results yet" in md
    assert "step 13 (rho-MAE > 0.1)" in md and "| stable |" in md
    assert "known limitation** — why" in md and "**NO**" in md
    assert "| 1e-06, — |" in md
    figure({"scenes": [scene]}, tmp_path / "f.png")
    assert (tmp_path / "f.png").stat().st_size > 0
