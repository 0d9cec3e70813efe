"""--seed and --max-bounces take the range the tracer really handles, with one check
per flag across every subcommand that has it, and the Python API raises a clear ValueError."""
import numpy as np
import pytest

from app.errors import UsageError
from app.cli import build_parser, main
from tracer import load_scene, render
from tracer.integrator import MAX_BOUNCES, Integrator
from tracer.rng import MAX_SEED
from cli_checks import one_line_error

HUGE = str(2**80)


@pytest.fixture(scope="module")
def cornell():
    return load_scene("cornell")


def commands(tmp_path):
    out = str(tmp_path / "never")
    return {
        "render": ["render", "--scene", "cornell", "--res", "4x4", "--spp", "1", "--out", out, "--quiet"],
        "stimuli": ["stimuli", "--scene", "cornell", "--spp", "1", "--res", "4x4", "--out", out, "--quiet"],
        "observe": ["observe", "--scenes", "cornell", "--variants", "1", "--spp", "1", "--subjects", "2",
                    "--res", "4x4", "--out", out, "--no-cache", "--quiet"],
        "bench": ["bench", "--scene", "cornell", "--res", "4x4", "--budget", "0.1", "--out", out, "--quiet"],
        "speed": ["speed", "--compare", "mitsuba"],
    }


SEED_COMMANDS = ("render", "stimuli", "observe")
BOUNCE_COMMANDS = ("render", "bench", "speed")


@pytest.mark.parametrize("command", SEED_COMMANDS)
@pytest.mark.parametrize("seed", [HUGE, str(2**63), "-1"])
def test_seed_out_of_range_is_one_line_naming_the_range(tmp_path, capsys, command, seed):
    assert main([*commands(tmp_path)[command], "--seed", seed]) == 2
    err = one_line_error(capsys)
    assert "--seed" in err and str(MAX_SEED) in err and seed in err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("command", BOUNCE_COMMANDS)
@pytest.mark.parametrize("bounces", [str(2**40), str(MAX_BOUNCES + 1), "-1"])
def test_max_bounces_out_of_range_is_one_line_naming_the_range(tmp_path, capsys, command, bounces):
    assert main([*commands(tmp_path)[command], "--max-bounces", bounces]) == 2
    err = one_line_error(capsys)
    assert "--max-bounces" in err and f"[0, {MAX_BOUNCES}]" in err
    assert list(tmp_path.iterdir()) == []


def test_view_checks_seed_and_max_bounces_like_render():
    from app.cli.commands.view import check_args

    for flag, value, needle in (("--seed", HUGE, str(MAX_SEED)), ("--max-bounces", str(2**40), str(MAX_BOUNCES))):
        args = build_parser().parse_args(["view", flag, value])
        with pytest.raises(UsageError, match=needle):
            check_args(args)


def test_every_seed_and_max_bounces_flag_says_its_range():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command").choices
    seen = {"--seed": [], "--max-bounces": []}
    for name, p in sub.items():
        for action in p._actions:
            for flag in seen:
                if flag in action.option_strings:
                    seen[flag].append(name)
                    assert ("2^63 - 1" if flag == "--seed" else str(MAX_BOUNCES)) in action.help, (name, flag)
    assert set(seen["--seed"]) == {"render", "view", "stimuli", "observe"}
    assert set(seen["--max-bounces"]) == {"render", "view", "bench", "speed"}


def test_the_largest_seed_renders(tmp_path, cornell):
    a = render(cornell, None, spp=1, seed=MAX_SEED, resolution=(4, 4), components=("D",))
    assert np.all(np.isfinite(a.image("D")))
    assert main(["render", "--scene", "cornell", "--res", "4x4", "--spp", "1", "--component", "D",
                 "--seed", str(MAX_SEED), "--out", str(tmp_path / "o"), "--quiet"]) == 0


@pytest.mark.parametrize("seed", [2**63, 2**80, -1, 1.5, "3", True])
def test_render_api_refuses_a_seed_outside_the_range(cornell, seed):
    with pytest.raises(ValueError, match=r"seed must be an integer in \[0, 2\^63 - 1"):
        render(cornell, None, spp=1, seed=seed, resolution=(4, 4))


@pytest.mark.parametrize("bounces", [2**40, MAX_BOUNCES + 1, -1, 2.0, None])
def test_integrator_and_render_refuse_max_bounces_outside_the_range(cornell, bounces):
    with pytest.raises(ValueError, match=rf"max_bounces must be an integer in \[0, {MAX_BOUNCES}\]"):
        Integrator(cornell, max_bounces=bounces)
    with pytest.raises(ValueError, match="max_bounces"):
        render(cornell, None, spp=1, max_bounces=bounces, resolution=(4, 4))


def test_the_range_ends_are_accepted(cornell):
    assert Integrator(cornell, max_bounces=MAX_BOUNCES).max_vertex == MAX_BOUNCES + 1
    assert Integrator(cornell, max_bounces=np.int64(0)).max_vertex == 1


def test_session_takes_the_same_seed_range(cornell):
    from app.interactive.session import Session, Settings

    view = cornell.view(None).with_resolution(4, 4)
    with pytest.raises(ValueError, match="seed"):
        Session(cornell, view, Settings(policy="balanced"), seed=2**63)
    with pytest.raises(ValueError, match="max_bounces"):
        Session(cornell, view, Settings(policy="balanced"), max_bounces=2**40)
    session = Session(cornell, view, Settings(policy="balanced", fps=100.0), seed=MAX_SEED)
    snap = session.step(0.3)
    assert np.all(np.isfinite(snap.image("gold")))
    ft = session.films.trace_dedicated("ID", 1.0)  # traced with a second seed derived from it
    assert ft.paths > 0


@pytest.mark.parametrize("value", ["1e6", "-1e6", "inf", "nan"])
def test_exposure_out_of_range_is_one_line(tmp_path, capsys, value):
    """2^1e6 overflowed into a traceback; an exposure is a number of stops within +-64, for
    pic render and for the viewer's session settings alike."""
    from app.interactive.session import Settings

    out = tmp_path / "o"
    assert main(["render", "--scene", "cornell", "--res", "8x8", f"--exposure={value}", "--spp", "1",
                 "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--exposure must lie in [-64, 64] stops" in err, err
    assert not out.exists()
    with pytest.raises(UsageError, match=r"--exposure must lie in \[-64, 64\] stops"):
        Settings(exposure=float(value)).validate()
    assert Settings(exposure=-64.0).validate().exposure == -64.0
