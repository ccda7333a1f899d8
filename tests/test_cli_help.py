"""Issue 16: ``odin-gs --help`` in workflow order, a description and defaults on every (sub)command,
and a lazy start (``--help`` imports no command module: no CasADi, SciPy or matplotlib).

The time it takes is a benchmark (bench/bench_cli.py), not a timed test.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

import pytest

from ground_station.cli import COMMANDS, build_parser

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("casadi", "matplotlib", "scipy", "ground_station.planner", "ground_station.commands.plan")


def _run_python(code: str) -> str:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True,
                          timeout=120).stdout


def test_help_imports_no_heavy_module():
    out = _run_python(
        "import sys, contextlib, io\n"
        "from ground_station.cli import main\n"
        "buf = io.StringIO()\n"
        "with contextlib.redirect_stdout(buf):\n"
        "    try: main(['--help'])\n"
        "    except SystemExit: pass\n"
        f"print([m for m in {HEAVY!r} if m in sys.modules])\n"
        "print('COMMANDS' in buf.getvalue() or 'COMMAND' in buf.getvalue())\n")
    loaded, shown = out.strip().splitlines()[-2:]
    assert loaded == "[]", loaded
    assert shown == "True"


def test_a_link_command_does_not_import_the_planner_or_matplotlib():
    # (the vehicle model, odin_fc.model, is CasADi: a link command loads it for the parameters hash)
    out = _run_python(
        "import sys\n"
        "from ground_station.cli import build_parser, _command_of\n"
        "build_parser(_command_of(['connect']))\n"
        f"print([m for m in {HEAVY[1:]!r} if m in sys.modules and m != 'scipy'])\n")
    assert out.strip().splitlines()[-1] == "[]"


def _help(parser: argparse.ArgumentParser) -> str:
    return parser.format_help()


def test_commands_are_listed_in_workflow_order():
    text = _help(build_parser(None))
    names = [name for name, _, _ in COMMANDS]
    positions = [text.index(f"\n    {name} ") for name in names]
    assert positions == sorted(positions)
    assert names[:3] == ["plan", "mission", "console"] and names[-2:] == ["campaign", "sweep"]
    assert names.index("upload") < names.index("arm") < names.index("start") < names.index("fault") \
        < names.index("replan") < names.index("resume")


def _walk(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()):
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, child in action.choices.items():
                yield from _walk(child, (*path, name))


def test_every_subcommand_has_its_own_description_and_shows_defaults():
    root = build_parser("*")
    seen = {}
    for path, parser in _walk(root):
        if not path:
            continue
        assert parser.description, f"odin-gs {' '.join(path)} has no description"
        seen[path] = parser.description
        _help(parser)  # formats without error
        formatter = parser.formatter_class(prog=parser.prog)
        for action in parser._actions:
            if not action.option_strings or action.default in (None, False, [], (), argparse.SUPPRESS):
                continue
            if isinstance(action, argparse._HelpAction):
                continue
            shown = formatter._expand_help(action)
            where = f"odin-gs {' '.join(path)} {action.option_strings[-1]}"
            assert "default" in shown.lower(), f"{where}: {shown!r}"
    # a sub-subcommand describes itself, not its parent
    assert seen[("param", "list")] != seen[("param",)]
    assert seen[("log", "plot")] != seen[("log", "dump")]
    assert ("plan", "min-time") in seen and ("mission", "run") in seen


@pytest.mark.parametrize("argv", [["param", "list", "--help"], ["log", "plot", "--help"],
                                  ["console", "--help"], ["replan", "--help"]])
def test_subcommand_help_runs(argv, capsys):
    from ground_station.cli import main

    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: odin-gs {' '.join(argv[:-1])}")


def test_every_command_module_is_in_the_table():
    """cli.py imports only the modules COMMANDS names: a module missing there would be unreachable."""
    modules = {p.stem for p in (ROOT / "ground_station" / "commands").glob("*.py") if p.stem != "__init__"}
    assert modules == {module for _, module, _ in COMMANDS}
    full = build_parser("*")
    sub = next(a for a in full._actions if isinstance(a, argparse._SubParsersAction))
    assert set(sub.choices) == {name for name, _, _ in COMMANDS}  # and no command outside it
