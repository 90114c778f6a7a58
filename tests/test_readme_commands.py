"""Every command in the README's code blocks runs as written, at tiny sizes, from an empty folder as
on a fresh clone: ``bash`` blocks line by line (``&&`` chains split), ``python`` blocks executed, a ``toml`` block
whose first line reads ``# NAME.toml — run with: COMMAND`` (or ``check with:``) written to NAME.toml and its
command run. A path in a command that exists in the repository (a shipped example) is given from the repository.

"At tiny sizes": ``--preset`` becomes ``tiny`` (added to ``run`` where absent), ``warpdem demo`` gets its hidden
``--preset tiny``. Setup lines (``pip install``, the test suite itself) are not run here. Commands that take
longer than a CI job may at the tiny preset (``gap diagnose``, ``gap selftest``, ``calibrate paper``) are parsed
by the real ``warpdem`` parser with every file they name checked to exist; they run in the slow test."""

import os
import re
import shlex
from pathlib import Path

import pytest

from warpdem.cli import build_parser, main

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
SETUP = ("pip", "python3", "python", "apt-get")
"""First words of lines that set up the machine or run this suite: not run by the suite."""
LONG = (("gap", "diagnose"), ("gap", "selftest"), ("calibrate", "paper"))
"""Commands whose tiny run exceeds a CI job: parsed here, run in :func:`test_long_readme_commands_run`."""


def blocks(text: str) -> list[tuple[str, str]]:
    """(language, body) of every fenced code block of the README."""
    return [(m.group(1), m.group(2)) for m in re.finditer(r"^```(\w*)\n(.*?)^```", text, re.S | re.M)]


def commands(text: str) -> list[tuple[list[str], str | None, str | None]]:
    """(argv, file name, file text) for each command: bash lines, and toml blocks with a run line."""
    out = []
    for language, body in blocks(text):
        if language == "bash":
            for line in body.splitlines():
                for part in line.split("&&"):
                    argv = shlex.split(part, comments=True)
                    if argv:
                        out.append((argv, None, None))
        elif language == "toml":
            head = re.match(r"#\s*(\S+\.toml)\s*—\s*(?:run|check) with:\s*(.+)", body.splitlines()[0])
            if head:
                out.append((shlex.split(head.group(2)), head.group(1), body))
    return out


def tiny(argv: list[str]) -> list[str]:
    """``argv`` at the tiny preset, repository paths made absolute."""
    args = [str(ROOT / a) if "/" in a and (ROOT / a).exists() else a for a in argv]
    if "--preset" in args:
        args[args.index("--preset") + 1] = "tiny"
    elif args[:2] == ["warpdem", "demo"]:
        args += ["--preset", "tiny"]
    elif args[:2] == ["warpdem", "run"] and "--list-params" not in args:
        args += ["--preset", "tiny"]
    return args


HARDWARE = ("--gpus", "--scheduler")
"""Options that need GPUs or a running Dask cluster: such commands are parsed (and their files checked) only."""


def parse_only(argv: list[str]) -> bool:
    """Whether a README command is checked by parsing only (too long for CI, or needs GPUs / a cluster)."""
    return tuple(argv[1:3]) in LONG or any(a in HARDWARE for a in argv)


ALL = commands(README.read_text())
RUN = [c for c in ALL if c[0][0] == "warpdem" and not parse_only(c[0])]
PARSE = [c for c in ALL if c[0][0] == "warpdem" and parse_only(c[0])]


def test_readme_has_commands_and_nothing_unknown():
    assert len(RUN) >= 8 and PARSE
    for argv, _, _ in ALL:
        assert argv[0] == "warpdem" or argv[0] in SETUP, f"README command {argv} is neither warpdem nor setup"


@pytest.fixture
def fresh(tmp_path, monkeypatch):
    """An empty working folder, as a fresh clone's user has (only the README's own files appear)."""
    monkeypatch.chdir(tmp_path)
    return tmp_path


def _run(argv, name, body, folder, capsys) -> tuple[int, str]:
    if name:
        (folder / name).write_text(body)
    code = main(tiny(argv)[1:])
    return code, capsys.readouterr().err


def test_readme_commands_run_in_order(fresh, capsys):
    """The README's commands one after the other in one folder, as a user types them (``render`` draws the
    folder the ``run`` before it wrote)."""
    for argv, name, body in RUN:
        if argv[1] == "doe":
            continue
        code, err = _run(argv, name, body, fresh, capsys)
        assert code == 0, f"{shlex.join(argv)} failed:\n{err[-2000:]}"
        assert "Traceback" not in err and "Module " not in err, err  # quiet: no Warp module-load lines
    assert (fresh / "runs" / "drop" / "renders").is_dir() and (fresh / "runs" / "metering" / "mass_flow.csv").is_file()


def test_readme_doe_campaigns_run_in_order(fresh, capsys):
    """The README's DOE commands in order in one folder: the campaign file its TOML block defines, then the same
    file on two Dask workers (each command's store and export appear). The first example's response has real
    scatter (the seeds of a row differ) and its factors and responses have different names."""
    import csv
    import tomllib

    doe = [c for c in RUN if c[0][1] == "doe"]
    assert doe
    first = tomllib.loads(doe[0][2])
    factors = {f["name"] for f in first["factors"]}
    assert not factors & set(first["responses"]) and first["seeds_per_row"] >= 2
    for argv, name, body in doe:
        code, err = _run(argv, name, body, fresh, capsys)
        assert code == 0, f"{shlex.join(argv)} failed:\n{err[-2000:]}"
        store = argv[argv.index("--store") + 1]
        assert (fresh / store).is_file()
        if "--export" in argv:
            export = fresh / argv[argv.index("--export") + 1]
            rows = list(csv.DictReader(export.open()))
            by_row = {}
            for r in rows:
                by_row.setdefault(r["row"], []).append(float(r["response." + first["responses"][0]]))
            assert all(len(set(v)) == len(v) > 1 for v in by_row.values()), by_row  # every row scatters


def test_readme_python_blocks_run(fresh):
    for language, body in blocks(README.read_text()):
        if language == "python":
            exec(compile(body, "README.md", "exec"), {"__name__": "__readme__"})


@pytest.mark.parametrize("argv,name,body", PARSE, ids=[" ".join(c[0][1:3]) for c in PARSE])
def test_long_readme_commands_parse(argv, name, body):
    parser, _ = build_parser()
    args = parser.parse_args(tiny(argv)[1:])
    for flag in ("--real",):
        if flag in argv:
            assert Path(tiny(argv)[argv.index(flag) + 1]).is_file(), f"{flag} file named in the README is missing"
    assert args.command == argv[1]


@pytest.mark.slow
@pytest.mark.parametrize("argv,name,body", PARSE, ids=[" ".join(c[0][1:3]) for c in PARSE])
def test_long_readme_commands_run(argv, name, body, fresh):
    assert main(tiny(argv)[1:]) == 0


def test_tiny_rewrites_presets():
    assert tiny(["warpdem", "gap", "selftest", "--preset", "small"])[-1] == "tiny"
    assert tiny(["warpdem", "run", "drop", "--out", "x"])[-2:] == ["--preset", "tiny"]
    assert "--preset" not in tiny(["warpdem", "run", "drop", "--list-params"])
    assert os.path.isabs(tiny(["warpdem", "x", "calibration/gap/data/table20_soilbin_cells.csv"])[-1])
