"""The HTML report's housekeeping: pages of runs that are no longer in the results go."""

from bench.reports.html_report import remove_stale_run_pages

KEPT, STALE = "0123456789abcdef", "fedcba9876543210"


def test_stale_run_pages_and_folders_go_the_current_ones_and_other_files_stay(tmp_path):
    runs = tmp_path / "runs"
    for key in (KEPT, STALE):
        (runs / key).mkdir(parents=True)
        (runs / key / "curves.png").write_bytes(b"png")
        (runs / f"{key}.html").write_text("<html></html>")
    (runs / "notes.txt").write_text("a user's file")
    (runs / "0123.html").write_text("not a run key")

    removed = remove_stale_run_pages(runs, {KEPT})

    assert sorted(p.name for p in removed) == [STALE, f"{STALE}.html"]
    assert sorted(p.name for p in runs.iterdir()) == sorted([KEPT, f"{KEPT}.html", "notes.txt", "0123.html"])
    assert (runs / KEPT / "curves.png").is_file()


def test_no_runs_folder_is_nothing_to_remove(tmp_path):
    assert remove_stale_run_pages(tmp_path / "runs", set()) == []
