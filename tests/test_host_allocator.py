"""bench.host_allocator: what `import bench` sets up, and that freed XLA buffers are reused."""

import json
import os
import subprocess
import sys

import pytest

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc malloc settings are Linux-only")

PROBE = r"""
import json, os, resource, subprocess, sys
import bench
from bench.host_allocator import configure_host_allocator
import jax, jax.numpy as jnp
x = jnp.ones((16 << 20,), jnp.float32)  # 64 MB
# a scalar out of 64 MB temporaries: XLA allocates them at each call and frees them at its end
reduce = jax.jit(lambda x: jnp.cumsum(jnp.sin(x) * 2.0)[::-1].sum())
per_call = []
for _ in range(20):
    r0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    reduce(x).block_until_ready()
    per_call.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - r0)
# the fewest faults of a call after the first ten: the reused heap grows to its peak over the
# first calls (XLA may free a call's buffers while the next one allocates) and then serves a call
# without faulting, while under glibc's defaults every call maps its temporaries afresh
faults = min(per_call[10:])
probe = "import bench; from bench.host_allocator import configure_host_allocator as c; print(c())"
child = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True).stdout.strip()
print(json.dumps({"setting": configure_host_allocator(), "faults_per_call": faults,
                  "tunables": os.environ.get("GLIBC_TUNABLES", ""), "child": child}))
"""


def probe(**env) -> dict:
    # XLA's default optimisation too (conftest lowers it for compile-bound tests): this probe's
    # cumsum over 64 MB runs 20 times, and unoptimised it takes minutes
    base = {k: v for k, v in os.environ.items() if k not in ("BENCH_HOST_ALLOCATOR", "GLIBC_TUNABLES", "XLA_FLAGS")}
    out = subprocess.run([sys.executable, "-c", PROBE], env={**base, **env}, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_freed_buffers_are_reused_and_children_start_on_huge_pages():
    default, system = probe(), probe(BENCH_HOST_ALLOCATOR="system")
    assert default["setting"] == "reuse" and default["child"] == "huge pages"
    assert "glibc.malloc.hugetlb=1" in default["tunables"]
    assert system["setting"] == "system" and system["child"] == "system" and system["tunables"] == ""
    # a 64 MB temporary is 16384 pages of 4 KB
    assert system["faults_per_call"] > 16000, system
    assert default["faults_per_call"] < 500, default


def test_existing_tunables_are_kept():
    env = {**os.environ, "GLIBC_TUNABLES": "glibc.malloc.tcache_count=7"}
    env.pop("BENCH_HOST_ALLOCATOR", None)
    out = subprocess.run(
        [sys.executable, "-c", "import os, bench; print(os.environ['GLIBC_TUNABLES'])"],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    assert out.stdout.strip() == "glibc.malloc.tcache_count=7:glibc.malloc.hugetlb=1"


def test_an_unknown_setting_names_the_variable_and_the_choices():
    out = subprocess.run(
        [sys.executable, "-c", "import bench"],
        env={**os.environ, "BENCH_HOST_ALLOCATOR": "fast"},
        capture_output=True,
        text=True,
    )
    assert out.returncode != 0
    assert "BENCH_HOST_ALLOCATOR='fast'" in out.stderr and "'system'" in out.stderr
