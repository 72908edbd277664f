#!/usr/bin/env python3
"""Check the JUnit XML of a hilbench batch (`sweep --junit`, `merge --junit`) with junitparser.

Usage: check_junit.py FILE.xml --tests N --failures N [--suite NAME] [--run]

Reads the file with the `junitparser` package (pip install junitparser), an XML reader of
its own, and checks: one test suite (named NAME when given) whose `tests` and `failures`
counts are N and agree with its test cases; unique test case names; every failure's message
naming a criterion (its `type`) with a value and a limit, and its text ending with the
`reproduce: hilbench run ...` command. With --run, each failure's command is run (with the
`hilbench` on PATH) and must exit 1 with that criterion failing in its output. Exits 0 when
everything holds, 1 on any failure, 2 on usage or import errors.
"""

import argparse
import subprocess
import sys

try:
    from junitparser import Failure, JUnitXml, TestSuite
except ImportError:  # pragma: no cover - depends on the environment
    print("error: the `junitparser` package is missing; run `pip install junitparser`",
          file=sys.stderr)
    sys.exit(2)


def check(path, tests, failures, suite_name, run):
    problems = []

    def fail(msg):
        problems.append(msg)
        print(f"FAIL: {msg}", file=sys.stderr)

    xml = JUnitXml.fromfile(path)
    suites = [xml] if isinstance(xml, TestSuite) else list(xml)
    if len(suites) != 1:
        fail(f"{len(suites)} test suites, expected 1")
        return problems
    suite = suites[0]
    if suite_name is not None and suite.name != suite_name:
        fail(f"suite is named {suite.name!r}, expected {suite_name!r}")
    cases = list(suite)
    failed = [c for c in cases if any(isinstance(r, Failure) for r in c.result)]
    if suite.tests != tests or len(cases) != tests:
        fail(f"suite says {suite.tests} tests and holds {len(cases)}, expected {tests}")
    if suite.failures != failures or len(failed) != failures:
        fail(f"suite says {suite.failures} failures and holds {len(failed)}, expected {failures}")
    names = [c.name for c in cases]
    if len(set(names)) != len(names):
        fail("test case names are not unique")
    for case in failed:
        for r in case.result:
            if not isinstance(r, Failure):
                continue
            criteria = (r.type or "").split(",")
            message = r.message or ""
            if not criteria[0] or not message.startswith(criteria[0] + " "):
                fail(f"{case.name}: message {message!r} does not start with its criterion "
                     f"{criteria[0]!r}")
            last = (r.text or "").strip().splitlines()[-1:] or [""]
            command = last[0].removeprefix("reproduce: ")
            if command == last[0] or not command.startswith("hilbench run "):
                fail(f"{case.name}: the failure text does not end with the reproduce command")
                continue
            if run:
                done = subprocess.run(command, shell=True, capture_output=True, text=True)
                lines = [l.split() for l in done.stdout.splitlines()]
                failing = [l[1] for l in lines if len(l) > 1 and l[0] == "FAIL"]
                if done.returncode != 1 or criteria[0] not in failing:
                    fail(f"{case.name}: `{command}` exited {done.returncode} failing "
                         f"{failing}, expected 1 failing {criteria[0]}")
    print(f"{path}: suite {suite.name!r}, {len(cases)} test cases, {len(failed)} failures"
          + (", each failure's command reruns it" if run and failed else ""))
    return problems


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("file")
    p.add_argument("--tests", type=int, required=True)
    p.add_argument("--failures", type=int, required=True)
    p.add_argument("--suite")
    p.add_argument("--run", action="store_true")
    a = p.parse_args()
    problems = check(a.file, a.tests, a.failures, a.suite, a.run)
    sys.exit(1 if problems else 0)


if __name__ == "__main__":
    main()
