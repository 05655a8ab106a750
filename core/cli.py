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
  :func:`positive_float` and :func:`thread_count` check a number in the parser, before anything
  heavy loads, with a message that names the range.
- **One declaration of the model options.** :func:`add_model_options` declares ``--weights``,
  ``--phi``, ``--num-classes``, ``--input-size``, ``--score-threshold`` and ``--threads`` once;
  :func:`resolve_settings` decides each setting once (command line, then ``training_info.json``,
  then the default) and says where each came from.

Example:
    >>> if __name__ == "__main__":   # doctest: +SKIP
    ...     cli.run(main)
"""
import argparse
import contextlib
import importlib.abc
import importlib.util
import os
import sys
import traceback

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


# --------------------------------------------------------------------------- model options

MODEL_OPTIONS = ("weights", "phi", "num_classes", "input_size", "score_threshold", "threads")


def add_model_options(parser, weights_help, include=MODEL_OPTIONS, required_weights=True, score_threshold_help=None,
                      threads_help="CPU threads of the runtime (default: all cores)"):
    """Declares the options that say which model to run and how, with one help text each.

    Args:
        parser (argparse.ArgumentParser): the command's parser.
        weights_help (str): what ``--weights`` takes for this command.
        include (Sequence[str]): which of :data:`MODEL_OPTIONS` to declare.
        required_weights (bool): ``--weights`` is required.
        score_threshold_help (str | None): replaces the default help of ``--score-threshold``
            where the option means something else (export.py: the export's own NMS threshold).
        threads_help (str): the help of ``--threads``.

    Returns:
        argparse._ArgumentGroup: the group holding them.
    """
    group = parser.add_argument_group("model")
    if "weights" in include:
        group.add_argument("--weights", required=required_weights, help=weights_help)
    if "phi" in include:
        group.add_argument("--phi", type=int, choices=PHI_RANGE, metavar="{0..7}",
                           help="scaling coefficient φ of a weights file (default: its training_info.json, else 0)")
    if "num_classes" in include:
        group.add_argument("--num-classes", type=positive_int,
                           help="classes of a weights file (default: its training_info.json, else the dataset's)")
    if "input_size" in include:
        group.add_argument("--input-size", type=positive_int,
                           help="network input side S of a weights file (default: its training_info.json, else φ's)")
    if "score_threshold" in include:
        group.add_argument("--score-threshold", type=probability, help=score_threshold_help or (
            "minimum detection score in [0, 1], the same on every backend (default: the training_info.json beside "
            "the model, else 0.5); an export refuses one below its own NMS threshold"))
    if "threads" in include:
        group.add_argument("--threads", type=thread_count, help=threads_help)
    return group


def resolve_settings(args, config, defaults, names=None, verbose=False, stream=None):
    """Each setting decided once: the command line, then ``training_info.json``, then the default.

    Args:
        args (argparse.Namespace): parsed options (a missing or None attribute means "not given").
        config (object | None): the model's run configuration (``core.run_config.RunConfig``).
        defaults (dict[str, object]): the value of each setting when neither gives one (a
            callable default is called with the settings decided so far, e.g. φ's input size).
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
        for name in values:
            print(f"  {name.replace('_', '-')}: {values[name]} ({sources[name]})", file=stream or sys.stdout)
    return values, sources
