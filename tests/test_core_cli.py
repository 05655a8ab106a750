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


def test_an_interrupt_wrapped_by_a_c_extension_still_exits_130(capsys):
    """Ctrl-C during TensorFlow's graph tracing surfaces as a SystemError caused by the KeyboardInterrupt."""

    def traced(argv):
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as interrupt:
            raise SystemError("<built-in function TFE_Py_Execute> returned a result with an exception set") from interrupt

    assert _exit_code(traced) == 130
    err = capsys.readouterr().err
    assert "tool: interrupted" in err and "Traceback" not in err and "SystemError" not in err

    def deeper(argv):  # the interrupt two links down, as the implicit context of a handler's error
        try:
            traced(argv)
        except SystemError:
            raise RuntimeError("while tracing") from None

    assert _exit_code(deeper) == 130  # `from None` hides the context in tracebacks but keeps __context__

    def unrelated(argv):
        try:
            raise ValueError("bad value")
        except ValueError as error:
            raise SystemError("wrapped") from error

    assert _exit_code(unrelated) == 1
    assert "unexpected error (a bug" in capsys.readouterr().err


# --- the shared types, the parser's hint, the model options on a subcommand, the early checks -------------


def test_input_size_is_a_multiple_of_the_coarsest_stride_and_the_other_types_name_their_range():
    from core.anchors import ANCHOR_STRIDES

    assert cli.INPUT_SIZE_MULTIPLE == max(ANCHOR_STRIDES) == 128
    assert [cli.input_size(text) for text in ("128", "512", "640")] == [128, 512, 640]
    for text, hint in (("100", "e.g. 128"), ("300", "e.g. 256 or 384"), ("0", "e.g. 128"), ("-256", "e.g. 128")):
        with pytest.raises(argparse.ArgumentTypeError, match=f"{text} is not a positive multiple of 128.*{hint}$"):
            cli.input_size(text)
    degrees = cli.number_in(0, 180)
    assert degrees("180") == 180.0 and degrees("0") == 0.0
    with pytest.raises(argparse.ArgumentTypeError, match=r"^180.5 is not in \[0, 180\]$"):
        degrees("180.5")
    assert cli.non_negative_float("0") == 0.0
    for text in ("-1", "inf", "nan"):
        with pytest.raises(argparse.ArgumentTypeError, match="must be 0 or a positive number"):
            cli.non_negative_float(text)
    assert cli.seed("4294967295") == 2**32 - 1
    with pytest.raises(argparse.ArgumentTypeError, match=r"-1 is not in \[0, 4294967295\]"):
        cli.seed("-1")


def test_a_value_starting_with_a_dash_gets_the_equals_hint_on_the_parser_and_its_subcommands(capsys):
    parser = cli.ArgumentParser(prog="tool")
    parser.add_argument("--camera")
    parser.add_argument("--threads", type=cli.thread_count)
    sub = parser.add_subparsers(dest="dataset").add_parser("linemod")
    sub.add_argument("--object-id", type=int)
    for argv, message in (
        (["--camera", "-286,1,1,1"], ("tool: error: argument --camera: -286,1,1,1 starts with '-' and reads as an "
                                     "option: write --camera=-286,1,1,1")),
        (["linemod", "--object-id", "-1e3"], ("argument --object-id: -1e3 starts with '-' and reads as an option: "
                                             "write --object-id=-1e3")),
        (["--threads", "-2"], "argument --threads: -2 threads"),  # a plain negative number is a value: its range error
        (["--camera"], "argument --camera: expected one argument"),  # nothing follows: argparse's own message
    ):
        with pytest.raises(SystemExit):
            parser.parse_args(argv)
        assert message in capsys.readouterr().err, argv
    assert parser.parse_args(["--camera=-286,1,1,1"]).camera == "-286,1,1,1"


def test_model_options_repeated_on_a_subcommand_keep_what_came_before_it():
    parser = cli.ArgumentParser()
    cli.add_model_options(parser, include=("weights", "phi", "input_size"), required_weights=False)
    sub = parser.add_subparsers(dest="dataset").add_parser("occlusion")
    cli.add_model_options(sub, include=("weights", "phi", "input_size"), repeated=True)
    before = parser.parse_args(["--phi", "2", "--input-size", "256", "occlusion"])
    after = parser.parse_args(["occlusion", "--phi", "3", "--verbose"])
    assert (before.phi, before.input_size, before.verbose) == (2, 256, False)
    assert (after.phi, after.input_size, after.verbose) == (3, None, True)
    with pytest.raises(SystemExit):
        parser.parse_args(["occlusion", "--input-size", "200"])


def test_model_config_and_resolve_settings_read_the_file_beside_the_model(tmp_path, capsys):
    from core import run_config

    weights = tmp_path / "m.weights.h5"
    assert cli.model_config(str(weights)) is None and cli.model_config(None) is None
    run_config.RunConfig(phi=1, input_size=256, num_classes=3, score_threshold=0.25).write(tmp_path / "training_info.json")
    config = cli.model_config(str(weights))
    args = argparse.Namespace(phi=None, num_classes=5, input_size=None, score_threshold=None, threads=None)
    values, sources = cli.resolve_settings(args, config, {"phi": 0, "num_classes": 8, "input_size": None,
                                                           "score_threshold": None, "threads": None}, verbose=True)
    assert values == {"phi": 1, "num_classes": 5, "input_size": 256, "score_threshold": 0.25, "threads": None}
    assert sources["phi"] == "training_info.json" and sources["num_classes"] == "command line"
    assert sources["threads"] == "default"
    printed = capsys.readouterr().out
    assert f"  phi: 1 ({tmp_path / 'training_info.json'})" in printed and "  num-classes: 5 (command line)" in printed
    (tmp_path / "training_info.json").write_text('{"phi": "one", "num_classes": 3}')
    with pytest.raises(ValueError, match=r"--weights .*m.weights.h5: .*training_info.json: phi = 'one'; expected an integer"):
        cli.model_config(str(weights))


def test_cheap_path_checks_name_the_option(tmp_path):
    weights = tmp_path / "m.weights.h5"
    with pytest.raises(FileNotFoundError, match=f"^--weights {weights}: no such file or folder$"):
        cli.check_exists(str(weights))
    weights.write_bytes(b"")
    cli.check_keras_weights(str(weights), "export.py")  # a Keras name: its bytes are weights.formats' to check
    (tmp_path / "model.onnx").write_bytes(b"")
    (tmp_path / "saved").mkdir()
    for path, what in ((tmp_path / "model.onnx", "an ONNX model"), (tmp_path / "saved", "a SavedModel folder")):
        with pytest.raises(ValueError, match=f"--weights {path}: export.py takes Keras weights .* not {what}; do X$"):
            cli.check_keras_weights(str(path), "export.py", "; do X")
    cli.check_dataset_root(argparse.Namespace(dataset_type="occlusion", occlusion_path=str(tmp_path)))
    with pytest.raises(FileNotFoundError, match=f"^occlusion {tmp_path / 'absent'}: no such file or folder$"):
        cli.check_dataset_root(argparse.Namespace(dataset_type="occlusion", occlusion_path=str(tmp_path / "absent")))
    cli.check_dataset_root(argparse.Namespace())  # a command without a dataset subcommand
