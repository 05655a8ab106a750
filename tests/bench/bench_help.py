"""How long every command's --help takes, and that it prints no TensorFlow log line.

Usage::

    python tests/bench/bench_help.py [--repeats 3]

Each command runs as a fresh subprocess (what a user types); the median wall time of ``--repeats``
runs is printed with the verdict against the 1 s aim (issue 16). A command whose help output has an
absl / oneDNN / cuInit line fails the run.
"""
import argparse
import pathlib
import statistics
import subprocess
import sys
import time

REPO = pathlib.Path(__file__).resolve().parents[2]
COMMANDS = ("train", "evaluate", "inference", "export", "benchmark", "debug", "synthesize", "convert_weights")
AIM_SECONDS = 1.0
LOG_MARKERS = ("absl::", "oneDNN", "cuInit", "I0000", "E0000", "W0000")


def time_help(command, repeats):
    times, logs = [], []
    for _ in range(repeats):
        start = time.perf_counter()
        result = subprocess.run([sys.executable, f"{command}.py", "--help"], cwd=REPO, capture_output=True, text=True,
                                check=False)  # fmt: skip
        times.append(time.perf_counter() - start)
        if result.returncode != 0:
            raise SystemExit(f"{command}.py --help exited {result.returncode}: {result.stderr[-500:]}")
        logs += [line for line in (result.stdout + result.stderr).splitlines() if any(m in line for m in LOG_MARKERS)]
    return statistics.median(times), logs


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=3, help="runs per command (default: 3)")
    args = parser.parse_args(argv)
    failed = False
    print(f"{'command':18s} {'median --help [s]':>18s}  verdict")
    for command in COMMANDS:
        seconds, logs = time_help(command, args.repeats)
        verdict = "ok" if seconds < AIM_SECONDS and not logs else ("TensorFlow logs: " + logs[0] if logs else "slow")
        failed |= verdict != "ok"
        print(f"{command + '.py':18s} {seconds:18.2f}  {verdict}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
