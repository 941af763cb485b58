"""Every script's flags: a bad value is exit status 2 and one ``error:`` line naming the flag, before any
work (issue 27, classes C and D). Run in-process through each script's ``main(argv)``: a refused flag
ends the script while its arguments are parsed, so nothing is simulated or fitted here."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pytest

from cloth_gym import cli
from tests.test_scripts import SCRIPTS, load_script

BAD_VALUES = ("-1", "0", "nan", "inf", "abc", "1.5", "99999999999999999999999", "")


def parser_of(module) -> argparse.ArgumentParser:
    """The script's parser, captured when its entry point parses (nothing after that runs)."""
    captured = []

    class Captured(Exception):
        pass

    def capture(self, args=None, namespace=None):
        captured.append(self)
        raise Captured

    entry = getattr(module, "parse_args", None) or module.main
    original = argparse.ArgumentParser.parse_args
    argparse.ArgumentParser.parse_args = capture
    try:
        entry([])
    except Captured:
        pass
    finally:
        argparse.ArgumentParser.parse_args = original
    return captured[0]


def refused_values(action: argparse.Action) -> list[str]:
    """The bad values the flag's type refuses (a path flag takes any name; it refuses none of these)."""
    refused = []
    for text in BAD_VALUES:
        try:
            action.type(text)
        except argparse.ArgumentTypeError:
            refused.append(text)
    return refused


def assert_flag_error(main, argv: list[str], flag: str, capsys, contains: str = "") -> str:
    """``main(argv)`` exits 2 with exactly one ``error:`` line, naming ``flag``, and no traceback."""
    capsys.readouterr()
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    err = capsys.readouterr().err
    assert exit_info.value.code == 2, err
    errors = [line for line in err.splitlines() if "error:" in line]
    assert len(errors) == 1 and f"argument {flag}" in errors[0], err
    assert "Traceback" not in err
    assert contains in errors[0], errors[0]
    return errors[0]


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda path: path.name)
def test_every_numeric_flag_is_typed_and_refuses_bad_values_with_exit_2(script: Path, tmp_path, capsys):
    """Each flag that takes a number goes through ``cloth_gym.cli`` (never a bare int/float, which take
    -1, nan or inf), and each value its type refuses ends ``main`` with exit 2 and one line naming the flag."""
    module = load_script(script.stem)
    parser = parser_of(module)
    placeholder = tmp_path / "placeholder.pt"  # required file flags need a file to get past their own check
    placeholder.write_bytes(b"")
    required = {"evaluate_agent": ["--model", str(placeholder), "--agent", str(placeholder)],
                "bench_mpc": ["--model", str(placeholder)],
                "check_bit_identity": ["--record", str(tmp_path / "r.npz")]}.get(script.stem, [])
    checked = 0
    for action in parser._actions:
        if not action.option_strings or action.help == argparse.SUPPRESS:
            continue
        assert action.type not in (int, float), f"{script.name} {action.option_strings[0]}: a bare {action.type}"
        if action.type is None or action.option_strings[0] in required:
            continue
        flag = action.option_strings[0]
        for value in refused_values(action):
            assert_flag_error(module.main, required + [flag, value], flag, capsys)
            checked += 1
    if script.stem != "update_docs":  # its flags are a switch and a folder
        assert checked, f"{script.name}: no typed flag found"


def test_flag_types_take_what_the_library_takes():
    assert cli.integer(1)("3") == 3 and cli.seed()(str(2**63 - 1)) == 2**63 - 1 and cli.real(0.0)("0.5") == 0.5
    for flag_type, text in ((cli.integer(1), "0"), (cli.integer(0, 5), "6"), (cli.seed(), str(2**63)),
                            (cli.seed(), "-1"), (cli.seed(10), str(2**63 - 10)), (cli.real(), "nan"),
                            (cli.real(), "-inf"), (cli.fraction(), "1.01"), (cli.integer(1), "2.0")):
        with pytest.raises(argparse.ArgumentTypeError):
            flag_type(text)


def test_output_and_input_types_refuse_the_wrong_kind_of_path(tmp_path):
    a_file = tmp_path / "file.txt"
    a_file.write_text("x")
    for flag_type, text in ((cli.output_dir(), a_file), (cli.output_dir(), a_file / "sub"), (cli.output_file(), tmp_path),
                            (cli.input_file(), tmp_path / "missing.pt"), (cli.input_file(), tmp_path)):
        with pytest.raises(argparse.ArgumentTypeError):
            flag_type(str(text))
    assert cli.output_dir()(str(tmp_path / "new")) == tmp_path / "new" and cli.input_file()(str(a_file)) == a_file



def test_file_stems_stay_inside_their_folder():
    for text in ("", ".", "..", "../paper_", "a/b", "a\\b", "x y"):
        with pytest.raises(argparse.ArgumentTypeError):
            cli.file_stem()(text)
    assert cli.file_stem()("paper_release_") == "paper_release_" and cli.file_stem()("v1.2-x") == "v1.2-x"

# ----------------------------------------------------------------------------- the cases, per script


def test_mbrl_flags_are_refused_before_any_work(tmp_path, capsys):
    mbrl = load_script("mbrl")
    out = ["--out-dir", str(tmp_path / "run")]
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    for argv, flag, says in ((["--cloth", "mass=abc"], "--cloth", "mass"), (["--cloth", "nosuchfield=1"], "--cloth", ""),
                             (["--cloth", "use_self_collision=ture"], "--cloth", "use_self_collision"),
                             (["--cloth", "mass=-1"], "--cloth", "mass"), (["--out-dir", str(a_file)], "--out-dir", ""),
                             (["--seed", "-1"], "--seed", ""), (["--iterations", "-1"], "--iterations", ""),
                             (["--latent-dim", "0"], "--latent-dim", ""), (["--branch-fraction", "2"], "--branch-fraction", ""),
                             (["--action-noise", "nan"], "--action-noise", ""),
                             (["--resume"], "--resume", "holds no checkpoint.npz")):
        assert_flag_error(mbrl.main, (out if "--out-dir" not in argv else []) + argv, flag, capsys, says)
    assert not (tmp_path / "run").exists()  # nothing was created
    args = mbrl.parse_args(out + ["--agent", "policy", "--cloth", "use_self_collision=yes"])
    assert args.config.cloth == {"use_self_collision": True} and args.config.latent_dim == mbrl.POLICY_LATENT_DIM


@pytest.fixture(scope="module")
def agent_files(tmp_path_factory):
    from agents import ClothModel
    from agents.control.latent_policy import LatentPolicy
    from agents.control.surrogate import LatentLayout
    from cgpdm.baselines import PCALinear
    from cloth_gym import DeadlineTransportTask
    from tests.test_defect_classes import episodes

    folder = tmp_path_factory.mktemp("agent_files")
    ClothModel(PCALinear(latent_dim=2)).fit(*episodes()).save(folder / "model.pt")
    LatentPolicy(LatentLayout.of(2, DeadlineTransportTask()).size, 2, (4,)).save(folder / "agent.pt")
    LatentPolicy(9, 2, (4,)).save(folder / "agent_d9.pt")
    (folder / "notes.txt").write_text("not a policy")
    import zipfile

    with zipfile.ZipFile(folder / "sb3.zip", "w") as archive:
        archive.writestr("data", "{}")
    return folder


def test_evaluate_agent_checks_its_files_before_any_episode(agent_files, capsys):
    evaluate = load_script("evaluate_agent")
    model, agent = str(agent_files / "model.pt"), str(agent_files / "agent.pt")
    for argv, flag in ((["--model", model, "--agent", str(agent_files / "missing.pt")], "--agent"),
                       (["--model", model, "--agent", str(agent_files / "notes.txt")], "--agent"),
                       (["--model", model, "--agent", str(agent_files / "sb3.zip")], "--agent"),
                       (["--model", model, "--agent", str(agent_files)], "--agent"),
                       (["--model", agent, "--agent", model], "--model"),  # swapped
                       (["--model", model, "--agent", str(agent_files / "agent_d9.pt")], "--agent"),
                       (["--model", model, "--agent", agent, "--seed", "-1"], "--seed")):
        assert_flag_error(evaluate.main, argv, flag, capsys)
    args = evaluate.parse_args(["--model", model, "--agent", agent])
    assert args.policy.obs_dim == args.loaded_model.latent_dim + 6


def test_train_agent_refuses_bad_and_ignored_flags(agent_files, capsys):
    train = load_script("train_agent")
    model = str(agent_files / "model.pt")
    for argv, flag in ((["--iterations", "-1"], "--iterations"), (["--n-envs", "0"], "--n-envs"),
                       (["--model", model, "--latent-dim", "3"], "--latent-dim"),
                       (["--model", str(agent_files / "agent.pt")], "--model"), (["--steps", "10"], "--steps")):
        assert_flag_error(train.main, argv, flag, capsys)
    args = train.parse_args(["--algo", "ppo", "--model", model])
    assert args.steps == 300_000 and args.loaded_model is not None


def test_policy_study_quickstart_and_bench_env_refuse_bad_flags(capsys):
    study, quickstart, bench = load_script("policy_study"), load_script("quickstart"), load_script("bench_env")
    for main, argv, flag in ((study.main, ["--seeds", "-1"], "--seeds"), (study.main, ["--seeds", "0", "0"], "--seeds"),
                             (study.main, ["--branch-fraction", "2"], "--branch-fraction"),
                             (bench.main, ["--set", "mass=abc"], "--set"), (bench.main, ["--steps", "110"], "--steps"),
                             (quickstart.main, ["--workers", "0"], "--workers"),
                             (quickstart.main, ["--agent-steps", "-3"], "--agent-steps")):
        assert_flag_error(main, argv, flag, capsys)


def test_field_overrides_type_each_value_like_its_field():
    from cloth_gym.sim import ClothConfig
    from cloth_gym.utils import field_overrides

    assert field_overrides(ClothConfig, ["use_self_collision=No", "n_side=6", "mass=0.5"], "--cloth") == \
        {"use_self_collision": False, "n_side": 6, "mass": 0.5}
    for pair, field in (("use_self_collision=ture", "use_self_collision"), ("mass=abc", "mass"), ("n_side=6.5", "n_side"),
                        ("initial_ee_position=0,x,1", "initial_ee_position")):
        with pytest.raises(ValueError, match=f"--cloth {field}: expected"):
            field_overrides(ClothConfig, [pair], "--cloth")
    assert np.isnan(field_overrides(ClothConfig, ["mass=nan"], "--cloth")["mass"])  # the range is ClothConfig's check
