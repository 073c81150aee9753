"""LagrangeBench-format datasets: read, write, verify, statistics, windows and splits."""

from bench.data.errors import DatasetError
from bench.data.h5format import Trajectory, read_split, write_dataset
from bench.data.metadata import load_metadata

__all__ = ["DatasetError", "Trajectory", "read_split", "write_dataset", "load_metadata"]
