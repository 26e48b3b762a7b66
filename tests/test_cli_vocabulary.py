"""One CLI vocabulary: every command and subcommand of ``hoprep``, ``hoeval`` and ``hogsdf``
takes ``--no-progress`` and ``--debug``, required options say "(required)" and nothing else,
and the defaults the parsers show are the library's own (so they cannot drift apart)."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from cli import _common, hoeval_main, hogsdf_main, hoprep_main

PARSERS = {"hoprep": hoprep_main.build_parser, "hoeval": hoeval_main.build_parser,
           "hogsdf": hogsdf_main.build_parser}


def _leaves():
    """(command line, parser) of every command that runs (no further subcommand)."""
    out = []
    for build in PARSERS.values():
        for name, parser in _common.iter_parsers(build()):
            if not _common._subparsers(parser) and name not in PARSERS:
                out.append((name, parser))
    return out


LEAVES = _leaves()


def _option(parser: argparse.ArgumentParser, flag: str) -> argparse.Action:
    return parser._option_string_actions[flag]


def _find(command: str) -> argparse.ArgumentParser:
    return dict(LEAVES)[command]


def test_every_command_is_walked():
    names = {n for n, _ in LEAVES}
    assert {"hoprep synth obman", "hoprep synth dexycb", "hoprep build-sdf-samples",
            "hoprep export-gt", "hoprep demo", "hoprep mano-standin", "hoeval score",
            "hoeval leaderboard", "hoeval report", "hoeval gsdf train", "hoeval gsdf predict",
            "hoeval gsdf describe", "hoeval gsdf baseline", "hogsdf train", "hogsdf predict",
            "hogsdf describe", "hogsdf baseline"} <= names


@pytest.mark.parametrize("name,parser", LEAVES, ids=[n for n, _ in LEAVES])
def test_common_flags_and_required_help(name, parser):
    flags = set(parser._option_string_actions)
    assert {"--no-progress", "--debug", "--quiet"} <= flags, name
    assert _option(parser, "--quiet").dest == _option(parser, "--no-progress").dest == "no_progress"
    assert _option(parser, "--quiet").help == argparse.SUPPRESS  # hidden, deprecated
    text = parser.format_help()
    assert "(default: None)" not in text.replace("\n", " ").replace("  ", " ")
    fmt = parser._get_formatter()
    for action in parser._actions:
        if action.option_strings and action.required:
            help_text = fmt._get_help_string(action)
            assert help_text.endswith("(required)") or "required" in (action.help or "")
            assert "(default:" not in help_text, (name, action.option_strings)
    # the same names for the same things
    for flag in ("--workers", "--seed", "--mano-root", "--out"):
        if flag in flags:
            assert _option(parser, flag).dest == flag[2:].replace("-", "_")


def test_quiet_is_an_alias_and_debug_survives_the_command():
    parser = hoprep_main.build_parser()
    args = parser.parse_args(["synth", "obman", "--out", "x", "--num", "3", "--quiet"])
    assert args.no_progress is True
    args = parser.parse_args(["--debug", "synth", "obman", "--out", "x", "--num", "3"])
    assert args.debug is True and args.no_progress is False
    args = parser.parse_args(["export-gt", "obman", "r", "--out", "x", "--debug"])
    assert args.debug is True
    args = hogsdf_main.build_parser().parse_args(["predict", "--data", "d", "--out", "o", "--no-progress"])
    assert args.no_progress is True and getattr(args, "debug", False) is False


def _default(command: str, flag: str):
    return _option(_find(command), flag).default


def test_build_defaults_are_the_library_options():
    from hoprep.constants import NUM_SAMPLES
    from hoprep.pipeline.build import build_sdf_samples
    from hoprep.pipeline.config import BuildOptions, CheckOptions, SamplingOptions

    cmd = "hoprep build-sdf-samples"
    assert _default(cmd, "--num-samples") == SamplingOptions().num_samples == NUM_SAMPLES
    assert _common.param_default(build_sdf_samples, "num_samples") == NUM_SAMPLES
    assert _default(cmd, "--check-views") == CheckOptions().num_views
    assert _default(cmd, "--check-resolution") == CheckOptions().resolution
    assert _default(cmd, "--seed") == BuildOptions("d", "r", "s", "o").seed
    assert _default(cmd, "--workers") == _common.param_default(build_sdf_samples, "workers")
    # the help shows the value the library uses
    assert f"(default: {NUM_SAMPLES})" in _find(cmd).format_help()


def test_synth_and_demo_defaults_are_the_library_ones():
    from cli.demo import run_demo
    from hoprep.synth import dexycb, obman
    from hoprep.synth.grasp import GraspOptions

    for layout, gen in (("obman", obman.generate), ("dexycb", dexycb.generate)):
        cmd = f"hoprep synth {layout}"
        assert _default(cmd, "--seed") == _common.param_default(gen, "seed")
        assert _default(cmd, "--workers") == _common.param_default(gen, "workers")
        assert _default(cmd, "--share-penetrating") == GraspOptions().share_penetrating
        assert _default(cmd, "--share-separated") == GraspOptions().share_separated
    for name in ("num_subjects", "num_sequences", "num_serials", "num_frames"):
        assert _default("hoprep synth dexycb", f"--{name.replace('_', '-')}") == \
            _common.param_default(dexycb.generate, name)
    for name in ("num", "seed", "workers", "weights"):
        assert _default("hoprep demo", f"--{name}") == _common.param_default(run_demo, name)


def test_score_defaults_are_the_conventions():
    """No flag given -> the CLI builds exactly the default protocol's Conventions, and each
    help text names the preset values (not a copy that could drift)."""
    from hoeval.metrics.conventions import DEFAULT_PROTOCOL, PROTOCOLS, Conventions, for_protocol

    parser = hoeval_main.build_parser()
    args = parser.parse_args(["score", "pred", "--gt", "gt"])
    assert args.protocol == DEFAULT_PROTOCOL and args.seed == Conventions().seed
    given = {k: getattr(args, a) for k, a in (("align", "align"), ("joints", "joints"),
                                              ("center", "center"), ("n_points", "points"),
                                              ("iou_points", "iou_points"),
                                              ("inside_test", "inside_test"), ("voxel_size_m", "voxel"))}
    assert all(v is None for v in given.values())  # the protocol decides
    assert for_protocol(args.protocol, seed=args.seed, **given) == for_protocol(DEFAULT_PROTOCOL)
    text = " ".join(_find("hoeval score").format_help().split())
    halo = PROTOCOLS["halo"]
    assert f"halo: {halo['n_points']}" in text and f"halo: {halo['iou_points']}" in text
    assert f"(default: {PROTOCOLS[DEFAULT_PROTOCOL]['voxel_size_m'] * 100:g})" in text


def test_report_defaults_are_the_library_ones():
    from hoeval.report import build_leaderboard, build_report

    assert _default("hoeval leaderboard", "--n-boot") == _common.param_default(build_leaderboard, "n_boot")
    assert _default("hoeval leaderboard", "--seed") == _common.param_default(build_leaderboard, "seed")
    assert _default("hoeval leaderboard", "--gallery") == _common.param_default(build_leaderboard, "gallery_k")
    assert _default("hoeval report", "--gallery") == _common.param_default(build_report, "gallery_k")


def test_gsdf_help_shows_the_default_config():
    from hogsdf.config import get_config

    tiny = get_config(hogsdf_main.DEFAULT_CONFIG.name)
    assert _default("hogsdf train", "--config") == tiny.name
    text = " ".join(_find("hogsdf train").format_help().split())
    assert f"tiny: {tiny.epochs})" in text and f"tiny: {tiny.pose_warmup})" in text
    assert f"tiny: {tiny.recon_scale})" in text
    predict = " ".join(_find("hoeval gsdf predict").format_help().split())
    assert f"tiny: {tiny.mesh_resolution})" in predict


def test_formatter_required_and_positionals():
    p = argparse.ArgumentParser(formatter_class=_common._DefaultsFormatter)
    p.add_argument("pos", help="a positional")
    p.add_argument("--need", required=True, help="needed")
    p.add_argument("--said", required=True, help="needed (required)")
    p.add_argument("--opt", type=int, default=3, help="optional")
    text = " ".join(p.format_help().split())
    assert "needed (required)" in text and "(required) (required)" not in text
    assert "(default: None)" not in text and "optional (default: 3)" in text
    assert "a positional (default" not in text and "a positional (required" not in text


def test_near_surface_count_is_todays_rule():
    """The counts build-sdf-samples has written (round, then even); 20,000 and 4,000 also
    agree with a floor rule, which differs from it on small counts."""
    from hoprep.geometry.sampling import near_surface_count, sdf_sample_points

    assert near_surface_count(20000) == 18800 and near_surface_count(4000) == 3760
    assert near_surface_count(2) == 2          # round(1.88) = 2 (floor would give 0)
    assert near_surface_count(17) == 16        # round(15.98) = 16 (floor: 14)
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float) * 0.5
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    _, src = sdf_sample_points(v, f, np.random.default_rng(0), n_total=17)
    assert (src == -1).sum() == 17 - 16
