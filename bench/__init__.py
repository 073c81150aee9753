"""Neural SPH benchmark suite."""

__version__ = "0.5.1"  # part of every run-store key: bump when results change
