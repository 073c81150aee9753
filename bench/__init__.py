"""Neural SPH benchmark suite."""

__version__ = "0.9.0"  # part of every run-store key: bump when results change
