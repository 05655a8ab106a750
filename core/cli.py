"""What every command line shares: a quiet start, one error handler, lazy heavy imports.

- **Quiet start.** :func:`quiet_logs` (called by each command before anything imports TensorFlow)
  sets ``TF_CPP_MIN_LOG_LEVEL=3``, which silences TensorFlow's C++ start-up lines (absl, oneDNN,
  ``cuInit``; the last reads like a failure on every CPU machine). ``--debug`` or
  ``EFFICIENTPOSE_DEBUG=1`` brings them back; a value the user set in the environment is kept.
- **One error handler.** :func:`run` calls a command's ``main`` and turns the errors a user can
  cause (bad files, bad options, unreadable data: ``OSError``, ``ValueError`` and this project's own
  error types) into one message on stderr and exit code 1, without a traceback. Usage errors exit
  with 1 too. ``--debug`` shows the traceback; an unexpected error (a bug) always shows it.
- **Fast --help.** :func:`lazy_import` defers a module (and TensorFlow behind it) until first use,
  so that ``--help`` and argument errors return at once.
- **One set of option types.** :func:`probability`, :func:`positive_int`, :func:`non_negative_int`,
  :func:`positive_float`, :func:`non_negative_float`, :func:`number_in`, :func:`input_size`,
  :func:`seed` and :func:`thread_count` check a number in the parser, before anything heavy
  loads, with a message that names the option and the range. :class:`ArgumentParser` adds a hint
  for a value that starts with ``-`` (``--camera=-286,...``).
- **One declaration of the model options.** :func:`add_model_options` declares ``--weights``,
  ``--phi``, ``--num-classes``, ``--input-size``, ``--score-threshold``, ``--threads`` and
  ``--verbose`` once; :func:`resolve_settings` decides each setting once (command line, then
  ``training_info.json``, read without TensorFlow by :func:`model_config`, then the default) and
  says where each came from.

Example:
    >>> if __name__ == "__main__":   # doctest: +SKIP
    ...     cli.run(main)
"""
import argparse
import contextlib
import importlib.abc
import importlib.util
import itertools
import os
import re
import sys
import traceback

from core import run_config

DEBUG_FLAG = "--debug"
DEBUG_ENVIRONMENT = "EFFICIENTPOSE_DEBUG"
DEBUG_HELP = "show tracebacks and TensorFlow's C++ logs (also EFFICIENTPOSE_DEBUG=1)"
# The modules of this project: their exception types are errors meant for the user.
PROJECT_MODULES = {
    "core", "weights", "generators", "augmentor", "eval", "runtime", "training", "synthesis", "model", "layers",
    "losses", "benchmark", "convert_weights", "debug", "evaluate", "export", "inference", "synthesize", "train",
    "__main__",
}  # fmt: skip
USAGE_ERROR_CODE = 2  # argparse's
PHI_RANGE = range(8)


def debug_enabled(argv=None):
    """``--debug`` on the command line or ``EFFICIENTPOSE_DEBUG`` set to a true value."""
    argv = sys.argv[1:] if argv is None else argv
    return DEBUG_FLAG in argv or os.environ.get(DEBUG_ENVIRONMENT, "").lower() in ("1", "true", "yes")


def quiet_logs(argv=None):
    """Silences TensorFlow's C++ start-up logs unless debugging; call before TensorFlow is imported.

    ``TF_CPP_MIN_LOG_LEVEL=3`` quiets TensorFlow's later C++ logs, but not the absl lines it prints
    while loading and on its first device query (TF 2.21 prints them whatever the variable says,
    measured), so TensorFlow's import is also run with the process' stderr (file descriptor 2)
    pointed at /dev/null, through an import hook: no command pays for TensorFlow before it needs it.
    """
    if debug_enabled(argv):
        return
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")
    if "tensorflow" not in sys.modules and not any(isinstance(f, _QuietTensorFlowFinder) for f in sys.meta_path):
        sys.meta_path.insert(0, _QuietTensorFlowFinder())


def silenced_stderr():
    """A context manager that points file descriptor 2 at /dev/null: C libraries' own logs (TensorFlow's,
    OpenCV's, FFmpeg's) are dropped while it is open; Python's ``sys.stderr`` is flushed first."""
    return _stderr_silenced()


@contextlib.contextmanager
def _stderr_silenced():
    sys.stderr.flush()
    saved, devnull = os.dup(2), os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 2)
    try:
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)


class _QuietTensorFlowFinder(importlib.abc.MetaPathFinder):
    """Finds ``tensorflow`` as usual, but executes it (and its first device query) with stderr silenced."""

    def find_spec(self, name, path=None, target=None):
        if name != "tensorflow":
            return None
        sys.meta_path.remove(self)
        spec = importlib.util.find_spec(name)
        if spec is not None and spec.loader is not None:
            spec.loader = _QuietLoader(spec.loader)
        return spec


class _QuietLoader(importlib.abc.Loader):
    def __init__(self, loader):
        self._loader = loader

    def create_module(self, spec):
        return self._loader.create_module(spec)

    def exec_module(self, module):
        with _stderr_silenced():
            self._loader.exec_module(module)
            module.config.list_physical_devices()  # the CUDA probe, which logs "failed call to cuInit"


def lazy_import(name):
    """The module ``name``, executed only when one of its attributes is first used."""
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.find_spec(name)
    loader = importlib.util.LazyLoader(spec.loader)
    spec.loader = loader
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    loader.exec_module(module)
    return module


def is_user_error(error):
    """True for errors that bad input causes: OSError, ValueError, and this project's own types."""
    if isinstance(error, (OSError, ValueError)):
        return True
    return any(cls.__module__.split(".")[0] in PROJECT_MODULES for cls in type(error).__mro__[:-1])


def run(main, argv=None, program=None):
    """Runs ``main(argv)`` and exits: 0 on success, 1 with one clear message on a user error.

    Args:
        main (callable): the command's ``main(argv)``; its return value, when an int, is the exit code.
        argv (list[str] | None): the arguments (default: ``sys.argv[1:]``).
        program (str | None): the name in messages (default: the script's file name).
    """
    argv = sys.argv[1:] if argv is None else list(argv)
    program = program or os.path.basename(sys.argv[0])
    debug = debug_enabled(argv)
    try:
        result = main(argv)
    except SystemExit as stop:
        if stop.code is None or stop.code == 0:
            sys.exit(0)
        if isinstance(stop.code, int):
            sys.exit(1 if stop.code == USAGE_ERROR_CODE else stop.code)
        message = str(stop.code)
        if debug and (stop.__cause__ or stop.__context__):
            traceback.print_exception(stop.__cause__ or stop.__context__)
        print(message if message.startswith(program) else f"{program}: {message}", file=sys.stderr)
        sys.exit(1)
    except KeyboardInterrupt:
        print(f"{program}: interrupted", file=sys.stderr)
        sys.exit(130)
    except Exception as error:  # noqa: BLE001  (the one top-level handler: user errors vs bugs)
        # Ctrl-C inside TensorFlow's C++ (graph tracing) comes back wrapped, e.g. as a SystemError
        # whose cause is the KeyboardInterrupt: still an interruption.
        chain, seen = [error], set()
        while chain and not isinstance(chain[-1], KeyboardInterrupt):
            link = chain.pop()
            seen.add(id(link))
            chain += [cause for cause in (link.__cause__, link.__context__) if cause is not None and id(cause) not in seen]
        if chain:
            print(f"{program}: interrupted", file=sys.stderr)
            sys.exit(130)
        if debug or not is_user_error(error):
            traceback.print_exc()
            if not is_user_error(error):
                print(f"{program}: unexpected error (a bug, please report it with the traceback above)",
                      file=sys.stderr)  # fmt: skip
            sys.exit(1)
        print(f"{program}: {error}", file=sys.stderr)
        print(f"(run with {DEBUG_FLAG} for the traceback)", file=sys.stderr)
        sys.exit(1)
    sys.exit(result if isinstance(result, int) else 0)


# --------------------------------------------------------------------------- option types


def _number(text, kind, name):
    try:
        return kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not {name}") from None


def probability(text):
    """An argparse type: a float in [0, 1] (a score threshold, a fraction)."""
    value = _number(text, float, "a number")
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"{text} is not in [0, 1]")
    return value


def positive_int(text):
    """An argparse type: an integer >= 1."""
    value = _number(text, int, "a whole number")
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text} must be at least 1")
    return value


def non_negative_int(text):
    """An argparse type: an integer >= 0."""
    value = _number(text, int, "a whole number")
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text} must be 0 or more")
    return value


def positive_float(text):
    """An argparse type: a finite float > 0."""
    value = _number(text, float, "a number")
    if not (value > 0.0 and value != float("inf")):
        raise argparse.ArgumentTypeError(f"{text} must be a positive number")
    return value


def thread_count(text):
    """An argparse type: a thread count >= 1 (the runtimes' own default is to leave it out)."""
    value = _number(text, int, "a whole number")
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text} threads: give 1 or more, or leave --threads out for all cores")
    return value


def non_negative_float(text):
    """An argparse type: a finite float >= 0 (a blur sigma, a noise level)."""
    value = _number(text, float, "a number")
    if not 0.0 <= value < float("inf"):
        raise argparse.ArgumentTypeError(f"{text} must be 0 or a positive number")
    return value


def number_in(low, high, kind=float):
    """An argparse type factory: a number of ``kind`` in [low, high] (e.g. degrees in [0, 180])."""

    def number(text):
        value = _number(text, kind, "a whole number" if kind is int else "a number")
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"{text} is not in [{low}, {high}]")
        return value

    number.__name__ = f"{kind.__name__} in [{low}, {high}]"
    return number


# The network's input side: a multiple of the coarsest feature level's stride (P7: 2^7, model.MAX_STRIDE).
INPUT_SIZE_MULTIPLE = 128


def input_size(text):
    """An argparse type: a network input side S, a positive multiple of 128 (128, 256, 512, ...)."""
    value = _number(text, int, "a whole number")
    if value < INPUT_SIZE_MULTIPLE or value % INPUT_SIZE_MULTIPLE:
        lower = value // INPUT_SIZE_MULTIPLE * INPUT_SIZE_MULTIPLE
        nearest = f"{lower} or {lower + INPUT_SIZE_MULTIPLE}" if lower >= INPUT_SIZE_MULTIPLE else str(INPUT_SIZE_MULTIPLE)
        raise argparse.ArgumentTypeError(f"{text} is not a positive multiple of {INPUT_SIZE_MULTIPLE} (the stride of "
                                         f"the coarsest feature level, P7); e.g. {nearest}")  # fmt: skip
    return value


SEED_RANGE = (0, 2**32 - 1)  # what NumPy's seeding takes


def seed(text):
    """An argparse type: a random seed, an integer in :data:`SEED_RANGE`."""
    return number_in(*SEED_RANGE, kind=int)(text)


def momentum(text):
    """An argparse type: a moving-average momentum in [0, 1) (1 would keep the statistics at their start)."""
    value = _number(text, float, "a number")
    if not 0.0 <= value < 1.0:
        raise argparse.ArgumentTypeError(f"{text} is not in [0, 1)")
    return value


class ArgumentParser(argparse.ArgumentParser):
    """argparse's parser, with a hint for a value that starts with ``-``.

    argparse reads ``--camera -286,1,1,1`` as the option ``--camera`` followed by another option,
    and says "expected one argument". This parser says to write ``--camera=-286,1,1,1`` instead.
    Its subparsers (``add_subparsers``) are of this class too.
    """

    def parse_known_args(self, args=None, namespace=None):
        self._tokens = list(sys.argv[1:] if args is None else args)
        return super().parse_known_args(args, namespace)

    def error(self, message):
        match = re.fullmatch(r"argument (\S+): expected one argument", message)
        if match:
            names, tokens = match.group(1).split("/"), getattr(self, "_tokens", [])
            for option, value in itertools.pairwise(tokens):
                if option in names and value.startswith("-") and len(value) > 1:
                    message = (f"argument {option}: {value} starts with '-' and reads as an option: write "
                               f"{option}={value}")  # fmt: skip
                    break
        super().error(message)


# --------------------------------------------------------------------------- model options

MODEL_OPTIONS = ("weights", "phi", "num_classes", "input_size", "score_threshold", "threads")
WEIGHTS_HELP = ("the model: train.py's .weights.h5, a .keras model, the original EfficientPose's .h5, or an export "
                "(SavedModel folder, .onnx, .xml, .tflite) with its training_info.json")  # fmt: skip
KERAS_WEIGHTS = (".weights.h5", ".keras", ".h5")
SCORE_THRESHOLD_HELP = ("minimum detection score in [0, 1], the same on every backend (default: the training_info.json "
                        "beside the model, else 0.5 for Keras weights and the export's own for an export); an export "
                        "refuses one below its own NMS threshold (export.py --score-threshold)")  # fmt: skip
VERBOSE_HELP = "print each model setting and where it came from (command line, training_info.json or default)"


def add_model_options(parser, weights_help=WEIGHTS_HELP, include=MODEL_OPTIONS, required_weights=True,
                      score_threshold_help=None, threads_help="CPU threads of the runtime (default: all cores)",
                      verbose=True, repeated=False):  # fmt: skip
    """Declares the options that say which model to run and how, with one help text each.

    Args:
        parser (argparse.ArgumentParser): the command's parser.
        weights_help (str): what ``--weights`` takes for this command (default: any model file).
        include (Sequence[str]): which of :data:`MODEL_OPTIONS` to declare.
        required_weights (bool): ``--weights`` is required.
        score_threshold_help (str | None): replaces the default help of ``--score-threshold``
            where the option means something else (export.py: the export's own NMS threshold).
        threads_help (str): the help of ``--threads``.
        verbose (bool): declare ``--verbose`` too (print where each setting came from).
        repeated (bool): the options are declared a second time, on a dataset subparser, so that
            they may follow the subcommand: no defaults there (``argparse.SUPPRESS``), which would
            replace the values given before it, and ``--weights`` is never required.

    Returns:
        argparse._ArgumentGroup: the group holding them.
    """
    group = parser.add_argument_group("model")
    default = {"default": argparse.SUPPRESS} if repeated else {}
    if "weights" in include:
        group.add_argument("--weights", required=required_weights and not repeated, help=weights_help, **default)
    if "phi" in include:
        group.add_argument("--phi", type=int, choices=PHI_RANGE, metavar="{0..7}", **default,
                           help="scaling coefficient φ of a weights file (default: its training_info.json, else 0)")
    if "num_classes" in include:
        group.add_argument("--num-classes", type=positive_int, **default,
                           help="classes of a weights file (default: its training_info.json, else the dataset's)")
    if "input_size" in include:
        group.add_argument("--input-size", type=input_size, metavar="S", **default,
                           help="network input side S of a weights file, a multiple of 128 (default: its "
                                "training_info.json, else φ's: 512 at φ=0); another size than the trained one "
                                "is allowed, with a warning: the depths then suit images scaled alike")  # fmt: skip
    if "score_threshold" in include:
        group.add_argument("--score-threshold", type=probability, help=score_threshold_help or SCORE_THRESHOLD_HELP,
                           **default)  # fmt: skip
    if "threads" in include:
        group.add_argument("--threads", type=thread_count, help=threads_help, **default)
    if verbose:
        group.add_argument("--verbose", action="store_true", help=VERBOSE_HELP, **default)
    return group


def check_exists(path, option="--weights"):
    """Refuses, before anything loads, a path where nothing is (``--weights W: no such file or folder``)."""
    if path is not None and not os.path.exists(path):
        raise FileNotFoundError(f"{option} {path}: no such file or folder")


def check_dataset_root(args):
    """Refuses, before anything loads, a dataset subcommand's folder that does not exist
    (``occlusion PATH``: ``args.dataset_type`` and ``args.<type>_path``, as ``generators`` declares them)."""
    kind = getattr(args, "dataset_type", None)
    if kind:
        check_exists(getattr(args, f"{kind}_path", None), kind)


# What a command that builds the Keras network (export.py, benchmark.py, debug.py --training-step) cannot read.
EXPORT_SUFFIXES = {".onnx": "an ONNX model", ".xml": "an OpenVINO IR", ".tflite": "a TFLite model"}


def check_keras_weights(path, command, note=""):
    """Refuses an export where ``command`` needs Keras weights, before anything loads.

    Args:
        path (str): ``--weights``.
        command (str): the command's name, for the message.
        note (str): what to do instead, appended to the message.

    Raises:
        FileNotFoundError: nothing is at ``path``.
        ValueError: ``path`` is a SavedModel folder, an ``.onnx``, ``.xml`` or ``.tflite``.
    """
    check_exists(path)
    what = "a SavedModel folder" if os.path.isdir(path) else next(
        (name for suffix, name in EXPORT_SUFFIXES.items() if path.lower().endswith(suffix)), None)  # fmt: skip
    if what is not None:
        raise ValueError(f"--weights {path}: {command} takes Keras weights (.weights.h5, .keras, or the original "
                         f"EfficientPose's .h5), not {what}{note}")  # fmt: skip


def model_config(path, option="--weights"):
    """The run configuration (``training_info.json``) of the model at ``path``, read without TensorFlow.

    Returns:
        core.run_config.RunConfig | None: None without ``path`` or without a file beside it.

    Raises:
        ValueError: the file is not a valid run configuration (the option, the file and the key named).
    """
    if path is None:
        return None
    try:
        return run_config.read_for_model(path)
    except run_config.RunConfigError as error:
        raise ValueError(f"{option} {path}: {error}") from None


def resolve_settings(args, config, defaults, names=None, verbose=False, stream=None):
    """Each setting decided once: the command line, then ``training_info.json``, then the default.

    Args:
        args (argparse.Namespace): parsed options (a missing or None attribute means "not given").
        config (object | None): the model's run configuration (``core.run_config.RunConfig``).
        defaults (dict[str, object]): the value of each setting when neither gives one (a
            callable default is called with the settings decided so far, e.g. φ's input size;
            None: the model's own, which the loader decides).
        names (Sequence[str] | None): the settings, in order (default: ``defaults``' keys).
        verbose (bool): print where each setting came from.
        stream (file | None): where to print (default: stdout).

    Returns:
        tuple[dict, dict]: the values and, per setting, ``"command line"``,
        ``"training_info.json"`` or ``"default"``.
    """
    values, sources = {}, {}
    for name in names or list(defaults):
        given = getattr(args, name, None)
        recorded = getattr(config, name, None) if config is not None else None
        if given is not None:
            values[name], sources[name] = given, "command line"
        elif recorded is not None:
            values[name], sources[name] = recorded, "training_info.json"
        else:
            default = defaults.get(name)
            values[name], sources[name] = (default(values) if callable(default) else default), "default"
    if verbose:
        recorded_in = getattr(config, "path", None) or "training_info.json"
        print("model settings:", file=stream or sys.stdout)
        for name in values:
            value = "not set, the model's or the runtime's own" if values[name] is None else values[name]
            source = recorded_in if sources[name] == "training_info.json" else sources[name]
            print(f"  {name.replace('_', '-')}: {value} ({source})", file=stream or sys.stdout)
    return values, sources
