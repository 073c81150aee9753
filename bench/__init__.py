"""Neural SPH benchmark suite."""

from bench.host_allocator import configure_host_allocator

__version__ = "0.11.0"  # part of every run-store key: bump when results change

# before jax's CPU client starts its threads (see bench.host_allocator)
configure_host_allocator()
