import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def readme_commands():
    text = (ROOT / "README.md").read_text()
    block = re.search(r"```bash\n(.*?)```", text, re.S).group(1)
    return [line for line in block.splitlines() if line.strip()]


def test_readme_opens_with_exactly_two_commands():
    text = (ROOT / "README.md").read_text()
    first_block = text.index("```bash")
    assert text[:first_block].count("\n") <= 2, "the two commands must be the README's first lines"
    main_cmd, test_cmd = readme_commands()
    assert "bench run all" in main_cmd and main_cmd.startswith("pip install")
    assert test_cmd.endswith("pytest") and "[test]" in test_cmd


def test_ci_runs_the_readme_test_command():
    _, test_cmd = readme_commands()
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert test_cmd in ci
    assert "set -euo pipefail" in ci


# ---- the README's command list and the CLI's parser agree -----------------------------------
def _leaf_parsers():
    """'datasets generate' -> its parser, for every command that runs (no sub-commands of its own)."""
    import argparse

    from bench.cli import build_parser

    def walk(parser, path):
        subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        if not subs:
            yield " ".join(path), parser
            return
        for name, child in subs[0].choices.items():
            yield from walk(child, [*path, name])

    return dict(walk(build_parser(), []))


def _flags(parser) -> set[str]:
    return {s for a in parser._actions for s in a.option_strings if s.startswith("--") and s != "--help"}


def _readme_command_lines() -> dict[str, str]:
    """The Commands block: command path -> the text of its lines (alternatives after `|` too),
    and "" -> the block's comment lines, which name the flags several commands share."""
    text = (ROOT / "README.md").read_text()
    block = re.search(r"## Commands\n+```bash\n(.*?)```", text, re.S).group(1)
    leaves = _leaf_parsers()
    found: dict[str, str] = {"": ""}
    for line in block.splitlines():
        if line.lstrip().startswith("#"):
            found[""] += " " + line
            continue
        for part in re.split(r"\s\|\s(?=bench )", line.split("  #")[0]):
            words = part.split()
            if not words or words[0] != "bench":
                continue
            path = next((p for n in (2, 1) if (p := " ".join(words[1 : 1 + n])) in leaves), None)
            if path is None and len(words) > 1 and words[1] in {p.split()[0] for p in leaves}:
                path = next(p for p in leaves if p.split()[0] == words[1] and p.endswith(("list", "all")))
            if path is not None:
                found[path] = found.get(path, "") + " " + part
    return found


def test_every_command_of_the_cli_is_in_the_readme_with_every_flag_it_takes():
    documented = _readme_command_lines()
    shared = set(re.findall(r"--[a-z0-9-]+", documented[""]))
    missing = {}
    for path, parser in _leaf_parsers().items():
        if path not in documented:
            missing[path] = "the command itself"
            continue
        undocumented = _flags(parser) - set(re.findall(r"--[a-z0-9-]+", documented[path])) - shared
        if undocumented:
            missing[path] = sorted(undocumented)
    assert not missing, f"README's command list misses: {missing}"


def test_every_flag_in_the_readme_is_one_its_command_takes():
    leaves = _leaf_parsers()
    documented = _readme_command_lines()
    offered_somewhere = set().union(*(_flags(p) for p in leaves.values()))
    wrong = {}
    for path, text in documented.items():
        flags = set(re.findall(r"--[a-z0-9-]+", text)) - {"--help"}
        bad = flags - (offered_somewhere if path == "" else _flags(leaves[path]))
        if bad:
            wrong[path or "the shared-flags comment"] = sorted(bad)
    assert not wrong, f"README names flags the parser does not take: {wrong}"
