"""How generated trajectories become train/valid/test, as LagrangeBench's gen_dataset.py splits them.

Several runs (TGV, DAM), sorted by seed: valid and test get ceil(n/4) runs each, train the rest.
One long run (RPF, LDC): the stored frames are cut chronologically, valid and test get
ceil(T/4) frames each, train the first T - 2 ceil(T/4).
"""

from __future__ import annotations

import math


def split_counts(n: int) -> tuple[int, int, int]:
    """(train, valid, test) counts for the 2_1_1 split of n runs or frames."""
    num_eval = math.ceil(n / 4)
    n_train = n - 2 * num_eval
    if n_train < 1:
        raise ValueError(f"{n} runs or frames are too few for a train/valid/test split; need at least 3")
    return n_train, num_eval, num_eval


def frame_ranges(n_frames: int) -> dict[str, tuple[int, int]]:
    """Frame [start, stop) of each split for one long trajectory."""
    n_train, n_valid, n_test = split_counts(n_frames)
    return {
        "train": (0, n_train),
        "valid": (n_train, n_train + n_valid),
        "test": (n_train + n_valid, n_train + n_valid + n_test),
    }


def run_ranges(n_runs: int) -> dict[str, tuple[int, int]]:
    """Run-index [start, stop) of each split, runs sorted by seed."""
    return frame_ranges(n_runs)


def sequence_lengths(n: int, frames_per_run: int, long_run: bool) -> tuple[int, int]:
    """metadata sequence_length_train/test as gen_dataset.py writes them.

    Several runs: the file count of a run folder (frames + config.yaml) minus 1, i.e. the frames.
    One long run: the frames of the split minus 1.
    """
    if long_run:
        n_train, n_eval, _ = split_counts(n)
        return n_train - 1, n_eval - 1
    return frames_per_run, frames_per_run
