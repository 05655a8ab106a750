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

Example:
    >>> if __name__ == "__main__":   # doctest: +SKIP
    ...     cli.run(main)
"""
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
    "anchors", "augmentor", "benchmark", "benchmarking", "convert_weights", "debug", "eval", "evaluate", "export", "generators",
    "geometry", "inference", "layers", "losses", "model", "outputs", "quantization", "recipes", "run_config",
    "runtime", "synthesis", "synthesize", "train", "training", "visualization", "weight_files", "cli", "__main__",
}  # fmt: skip
USAGE_ERROR_CODE = 2  # argparse's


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
