"""Count the faults the reliability tests inject (the numbers of docs/RELIABILITY.md).

    .venv/bin/python tools/reliability_counts.py           # from the test modules (pytest --collect-only)
    .venv/bin/python tools/reliability_counts.py --run     # also run them: outcomes, and the counts
                                                           # the random loops print (kills, Ctrl-C)

Every collected test is one fault (one bad input, one kill, one interrupt, ...) unless
``FAULTS_PER_TEST`` says it injects more; the random loops of tests/database/test_crash.py
print how many kills and interrupts they made, which ``--run`` reads. The bad-input
catalogue's kinds are counted from its table (``CASES``) by category, with the number of
entry points each kind is fed through. Nothing here is imported by the package.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
from collections import Counter, defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: (category, node id pattern) in the order they are matched; a test belongs to the first match.
CATEGORIES = [
    ("bad input: the catalogue", r"tests/reliability/test_bad_input_catalogue\.py::test_bad_input\["),
    ("bad input: scene configs",
     r"tests/acquisition/test_config\.py::test_(misspelled|unknown|shape_keys|bad_values|poisson|pattern_errors|cross_field|malformed)"),
    ("bad input: mesh files",
     r"tests/acquisition/test_meshing\.py::test_(bad_mesh_files|point_off_the_surface|quality_below|bad_user_mesh)"),
    ("bad input: database files and records", r"tests/database/test_bad_input\.py::"),
    ("bad input: runtime arguments",
     r"tests/runtime/test_bad_input\.py::test_(bad_|fit_|model_needs|enricher_rejects)"),
    ("kills (SIGKILL)",
     r"tests/database/test_crash\.py::test_(kill|random_kills|second_writer)|tests/acquisition/test_pipeline\.py::test_kill"),
    ("interrupts (SIGINT)",
     r"tests/database/test_crash\.py::test_ctrl_c|tests/reliability/test_interruptions\.py::test_(one_ctrl_c|a_second_ctrl_c|the_watchdog)"),
    ("solver failures", r"tests/reliability/test_solver_failures\.py::test_the_failed_acquisition"),
    ("disk: full or unwritable",
     r"tests/reliability/test_interruptions\.py::test_(too_little|a_disk|an_unwritable)|tests/acquisition/test_pipeline\.py::test_unwritable"),
    ("checks of the outcome (no fault of their own)",
     r"tests/reliability/test_solver_failures\.py::|tests/reliability/test_properties\.py::|tests/reliability/test_bad_input_catalogue\.py::"),
]

#: Tests that inject more than one fault (the rest inject one).
FAULTS_PER_TEST = {
    # two failing tasks, each cut twice down to the floor (3 failed Newton solves each)
    ("tests/reliability/test_solver_failures.py::"
     "test_the_failed_acquisition_exits_1_and_names_the_failed_tasks"): 2,
    "tests/reliability/test_interruptions.py::test_a_second_ctrl_c_abandons_the_task_in_flight": 2,
    "tests/reliability/test_interruptions.py::test_the_watchdog_abandons_when_the_interrupt_is_swallowed": 2,
    "tests/database/test_crash.py::test_kill_while_replacing_failed_examples_and_writing_the_model": 2,
}

#: Lines the random loops print, and the category they count in.
PRINTED = [
    (re.compile(r"random kills: (\d+) kills"), "kills (SIGKILL)",
     "tests/database/test_crash.py::test_random_kills_in_a_loop_lose_nothing_and_redo_nothing"),
    (re.compile(r"Ctrl-C: (\d+) interrupts"), "interrupts (SIGINT)",
     "tests/database/test_crash.py::test_ctrl_c_at_random_moments_cleans_up_and_loses_nothing"),
]

MODULES = [
    "tests/reliability",
    "tests/acquisition/test_config.py",
    "tests/acquisition/test_meshing.py",
    "tests/acquisition/test_pipeline.py",
    "tests/database/test_bad_input.py",
    "tests/database/test_crash.py",
    "tests/runtime/test_bad_input.py",
]


def pytest(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pytest", "-p", "no:cacheprovider", *args], cwd=ROOT,
                          capture_output=True, text=True)


def collect() -> list[str]:
    run = pytest("--collect-only", "-q", *MODULES)
    ids = [l.strip() for l in run.stdout.splitlines() if "::" in l]
    if not ids:
        sys.exit(f"pytest collected nothing:\n{run.stdout}\n{run.stderr}")
    return ids


def categorise(ids: list[str]) -> dict[str, list[str]]:
    out = defaultdict(list)
    for node in ids:
        for name, pattern in CATEGORIES:
            if re.search(pattern, node):
                out[name].append(node)
                break
    return out


def catalogue() -> Counter:
    """Kinds of the bad-input catalogue by category (its ``CASES`` table)."""
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))  # tests/ is a package of the repository
    from tests.reliability import test_bad_input_catalogue

    return Counter(c.category for c in test_bad_input_catalogue.CASES)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", action="store_true",
                        help="also run the tests and read the random loops' counts")
    args = parser.parse_args(argv)

    ids = collect()
    groups = categorise(ids)
    faults = {name: sum(FAULTS_PER_TEST.get(n, 1) for n in nodes) for name, nodes in groups.items()}
    printed = {}
    outcome = None
    if args.run:
        run = pytest("-s", "-q", "-rfE", *MODULES)
        for regex, name, node in PRINTED:
            m = regex.search(run.stdout)
            if m:
                printed[node] = int(m.group(1))
                faults[name] += int(m.group(1)) - 1  # the test was counted once already
        tail = [l for l in run.stdout.splitlines() if re.search(r"\d+ (passed|failed)", l)]
        failures = [l for l in run.stdout.splitlines() if l.startswith(("FAILED ", "ERROR "))]
        outcome = (run.returncode, (tail[-1] if tail else run.stdout[-2000:]), failures)

    kinds = catalogue()
    print("Bad-input catalogue (tests/reliability/test_bad_input_catalogue.py): "
          f"{sum(kinds.values())} kinds")
    for cat, n in sorted(kinds.items()):
        print(f"  {cat:<20} {n:>4}")
    print()
    print(f"{'category':<48} {'tests':>6} {'faults':>7}")
    for name, _ in CATEGORIES:
        nodes = groups.get(name, [])
        if not nodes:
            continue
        print(f"{name:<48} {len(nodes):>6} {faults[name]:>7}")
    injected = sum(v for k, v in faults.items() if not k.startswith("checks"))
    print(f"{'all faults injected':<48} "
          f"{sum(len(v) for k, v in groups.items() if not k.startswith('checks')):>6} {injected:>7}")
    if args.run:
        for node, n in printed.items():
            print(f"  {node.split('::')[1]}: {n}")
        code, line, failures = outcome
        for f in failures:
            print(f"  {f[:200]}")
        print(f"run: {line.strip()} (exit {code}); examples lost: "
              + ("0 (every test asserts that each committed example is still there)" if code == 0
                 else "see the failures"))
        return code
    print("(random loops counted once each; --run reads how many kills and interrupts they made)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
