"""core.cli: the option types, the shared model options, settings resolution and the error handler."""
import argparse
import types

import pytest

from core import cli


@pytest.mark.parametrize("kind, good, bad", [
    (cli.probability, {"0": 0.0, "1": 1.0, "0.25": 0.25}, ["1.5", "-0.2", "abc", "nan"]),
    (cli.positive_int, {"1": 1, "12": 12}, ["0", "-5", "2.5", "x"]),
    (cli.non_negative_int, {"0": 0, "7": 7}, ["-1", "1e3"]),
    (cli.positive_float, {"0.5": 0.5, "1000": 1000.0}, ["0", "-1", "inf", "nan", "a"]),
    (cli.thread_count, {"1": 1, "16": 16}, ["0", "-2"]),
])  # fmt: skip
def test_option_types_accept_their_range_and_name_what_is_wrong(kind, good, bad):
    for text, value in good.items():
        assert kind(text) == value
    for text in bad:
        with pytest.raises(argparse.ArgumentTypeError, match=r"\S"):
            kind(text)


def test_a_bad_value_is_a_usage_error_that_names_the_option(capsys):
    parser = argparse.ArgumentParser(prog="tool")
    cli.add_model_options(parser, "a model file")
    with pytest.raises(SystemExit) as stopped:
        parser.parse_args(["--weights", "m.onnx", "--threads", "-2"])
    assert stopped.value.code == 2
    assert "argument --threads: -2 threads" in capsys.readouterr().err


def test_model_options_are_declared_once_with_the_chosen_subset():
    parser = argparse.ArgumentParser()
    cli.add_model_options(parser, "w", include=("weights", "phi"), required_weights=False)
    args = parser.parse_args(["--phi", "3"])
    assert (args.weights, args.phi) == (None, 3)
    assert not hasattr(args, "score_threshold")
    with pytest.raises(SystemExit):
        parser.parse_args(["--phi", "8"])  # φ is 0..7


def test_settings_come_from_the_command_line_then_the_run_config_then_the_default(capsys):
    args = types.SimpleNamespace(phi=None, input_size=None, score_threshold=0.3)
    config = types.SimpleNamespace(phi=2, input_size=None, score_threshold=0.7)
    defaults = {"phi": 0, "input_size": lambda decided: 512 + 128 * decided["phi"], "score_threshold": 0.5}
    values, sources = cli.resolve_settings(args, config, defaults, verbose=True)
    # φ from the file; the input size from φ's default (512 + 2·128 = 768); the threshold as asked.
    assert values == {"phi": 2, "input_size": 768, "score_threshold": 0.3}
    assert sources == {"phi": "training_info.json", "input_size": "default", "score_threshold": "command line"}
    assert "phi: 2 (training_info.json)" in capsys.readouterr().out
    values, _ = cli.resolve_settings(types.SimpleNamespace(), None, defaults)
    assert values == {"phi": 0, "input_size": 512, "score_threshold": 0.5}


def _exit_code(main):
    with pytest.raises(SystemExit) as stopped:
        cli.run(main, argv=[], program="tool")
    return stopped.value.code


def test_run_turns_user_errors_into_one_line_and_interrupts_into_130(capsys):
    def bad_file(argv):
        raise FileNotFoundError("data/x.png: no such file")

    assert _exit_code(bad_file) == 1
    err = capsys.readouterr().err
    assert "tool: data/x.png: no such file" in err and "Traceback" not in err

    def interrupted(argv):
        raise KeyboardInterrupt

    assert _exit_code(interrupted) == 130

    def bug(argv):
        raise ZeroDivisionError("division by zero")

    assert _exit_code(bug) == 1
    assert "unexpected error (a bug" in capsys.readouterr().err
    assert _exit_code(lambda argv: 3) == 3
