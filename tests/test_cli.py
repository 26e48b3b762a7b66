"""The two commands: help texts, one-line errors, exit codes (run as real subprocesses)."""

from __future__ import annotations

import re
import subprocess
import sys

import pytest

from cli import _common, hoeval_commands, hoprep_commands


def _flat(text: str) -> str:
    """Help text without argparse's line wrapping (which also breaks after a hyphen)."""
    return re.sub(r"-\s+", "-", " ".join(text.split()))


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("prog,package", [("cli.hoprep_main", hoprep_commands),
                                          ("cli.hoeval_main", hoeval_commands)])
def test_help_lists_every_subcommand_with_a_description(prog, package):
    res = _run(prog, "--help")
    assert res.returncode == 0, res.stderr
    for mod in _common.discover(package):
        # The subcommand's own line: its name, then its whole one-line description.
        assert _flat(f"{mod.NAME} {mod.HELP}") in _flat(res.stdout), mod.NAME


@pytest.mark.parametrize("prog,package", [("cli.hoprep_main", hoprep_commands),
                                          ("cli.hoeval_main", hoeval_commands)])
def test_every_subcommand_has_help(prog, package):
    for mod in _common.discover(package):
        res = _run(prog, mod.NAME, "--help")
        assert res.returncode == 0, (mod.NAME, res.stderr)
        assert "usage:" in res.stdout


def test_expected_subcommands_exist():
    hoprep_names = {m.NAME for m in _common.discover(hoprep_commands)}
    hoeval_names = {m.NAME for m in _common.discover(hoeval_commands)}
    assert {"synth", "export-gt", "build-sdf-samples", "mano-standin"} <= hoprep_names
    assert {"score", "leaderboard", "report"} <= hoeval_names


def test_start_up_builds_only_the_named_command():
    """``hoeval --help`` does not import the libraries behind the commands' defaults."""
    code = ("import sys\nfrom cli import hoeval_main\ntry:\n    hoeval_main.main(['--help'])\n"
            "except SystemExit:\n    pass\n"
            "print(sorted(m for m in ('hoeval.report', 'hoeval.metrics', 'hoeval.score') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines()[-1] == "[]"


def test_error_is_one_line_without_traceback(tmp_path):
    missing = tmp_path / "no_such_dataset"
    res = _run("cli.hoprep_main", "export-gt", "obman", str(missing), "--out", str(tmp_path / "gt"))
    assert res.returncode != 0
    lines = [ln for ln in res.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, res.stderr
    assert "Traceback" not in res.stderr
    assert str(missing) in lines[0]


def test_debug_prints_the_traceback(tmp_path):
    missing = tmp_path / "no_such_dataset"
    res = _run("cli.hoprep_main", "--debug", "export-gt", "obman", str(missing), "--out", str(tmp_path / "gt"))
    assert res.returncode != 0
    assert "Traceback" in res.stderr


def test_mano_standin_command_writes_loadable_files(tmp_path):
    res = _run("cli.hoprep_main", "mano-standin", "--out", str(tmp_path))
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "MANO_RIGHT.pkl").is_file() and (tmp_path / "MANO_LEFT.pkl").is_file()
    assert "778 vertices" in res.stdout


def test_bad_arguments_are_value_errors_for_library_callers():
    """One way to catch a bad argument: ``ValueError`` (``InputError`` is one)."""
    from hoeval.metrics import Conventions, select
    from hoeval.metrics.conventions import for_protocol
    from hoprep.datasets import open_dataset
    from hoprep.errors import HoprepError, InputError, OutputError, UnsafePickleError
    from hoprep.runner import parse_shard

    assert issubclass(InputError, ValueError) and issubclass(UnsafePickleError, ValueError)
    assert issubclass(InputError, HoprepError) and not issubclass(OutputError, ValueError)
    for bad in (lambda: for_protocol("paper"), lambda: Conventions(voxel_size_m=0),
                lambda: Conventions(n_points=0), lambda: select(["no_such_metric"]),
                lambda: open_dataset("no_such_dataset", ".", "train"), lambda: parse_shard("1-2"),
                lambda: parse_shard("3/2")):
        with pytest.raises(ValueError) as info:
            bad()
        assert isinstance(info.value, InputError) and info.value.path is None
    assert InputError("a.obj", "no faces").path.name == "a.obj"


def test_hogsdf_help_lists_every_action_with_its_description():
    """The third command, ``hogsdf``: its top-level help names each action with its help line,
    and each action's own help runs."""
    import argparse

    from cli import hogsdf_main

    parser = hogsdf_main.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    res = _run("cli.hogsdf_main", "--help")
    assert res.returncode == 0, res.stderr
    listed = {a.dest: a.help for a in sub._choices_actions}
    assert {"train", "predict", "describe", "baseline", "import-release"} <= set(listed)
    for name, help_text in listed.items():
        assert help_text and _flat(f"{name} {help_text}") in _flat(res.stdout), name
        out = _run("cli.hogsdf_main", name, "--help")
        assert out.returncode == 0 and "usage: hogsdf " + name in out.stdout, (name, out.stderr)


def test_hoprep_and_hoeval_share_one_entry_point():
    from cli import hoeval_main, hoprep_main

    assert hoprep_main.build_parser().prog == "hoprep" and hoeval_main.build_parser().prog == "hoeval"
    assert hoprep_main.main.__code__ is hoeval_main.main.__code__   # one definition, two commands
