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
