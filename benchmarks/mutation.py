"""Mutation testing: does the suite catch small realistic bugs in the code where a silent bug costs data, safety or a
wrong published number? (docs/testing.md)

Three kinds of mutant, each applied to a throw-away copy of the source tree (never to the checkout):

* ``hand``: hand-made Python mutants of bugs that matter (the issue's five and a few more), each with the tests
  that must catch it. Fast: this is what CI runs (tests/test_mutation.py).
* ``c``: hand-made mutants of the firmware C (watchdog, limits, stall, parser length, CRC), each caught by the
  host-side unit tests (``make -C firmware/tests run``).
* ``mutmut``: every mutant mutmut 3 generates for one module at a time, with only that module's related tests (and
  of those, per mutant, only the tests that reach the mutated function). Slow: the benchmark. It writes a JSON
  result per module and the Markdown report docs/mutation-report.md (killed, survived, equivalent with a reason).

A mutant's pattern is a regular expression that must match exactly the stated number of times; when the code it
targets changed so that it no longer does, the run fails loudly ("mutant pattern not found") instead of passing.

Run: ``python -m benchmarks.mutation hand [--json]``, ``python -m benchmarks.mutation c``,
``python -m benchmarks.mutation mutmut --module rig/hardware/_framing.py ...`` (needs mutmut 3: ``pip install
'rig[mutation]'``, or ``--mutmut /path/to/venv/bin/mutmut``), ``python -m benchmarks.mutation report``.
Everything runs under ``nice -n 19`` with one worker: the machine is shared.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS_DIR = ROOT / "benchmarks" / "mutation-results"
REPORT = ROOT / "docs" / "mutation-report.md"
_COPY_IGNORE = shutil.ignore_patterns(".git", "mutants", "__pycache__", "build", "*.pyc", ".pytest_cache",
                                      "mutation-results", "*.rrd")


class MutantPatternError(RuntimeError):
    """A mutant's pattern no longer matches the code it targets (update the mutant, do not drop it)."""


@dataclasses.dataclass(frozen=True)
class Mutant:
    name: str
    path: str                 # relative to the repository root
    pattern: str              # regular expression (re.MULTILINE)
    replacement: str
    tests: tuple[str, ...]    # pytest node ids or files (hand), or the host test programs (c: firmware/tests/*.c)
    why: str                  # the bug it stands for
    count: int = 1            # how many matches the pattern must have

    def apply(self, root: Path) -> None:
        f = root / self.path
        text = f.read_text()
        new, n = re.subn(self.pattern, self.replacement, text, flags=re.MULTILINE)
        if n != self.count:
            raise MutantPatternError(f"mutant pattern not found: {self.name}: {self.pattern!r} matched {n} times "
                                     f"in {self.path}, expected {self.count}")
        f.write_text(new)


# --- hand-made Python mutants ------------------------------------------------------------------------------------
HAND: tuple[Mutant, ...] = (
    Mutant("identity-no-bend-direction-gate", "rig/vision/_identify.py",
           r"if abs\(res\) > t or not rel_ok\(prev_dir, d\):", "if abs(res) > t:",
           ("tests/test_vision_identify.py",),
           "marker identity without the bend-direction gate (a link folded against flexion is accepted)"),
    Mutant("identity-bend-tolerance-tripled", "rig/vision/_identify.py",
           r"b1_curve, b2_curve, tol = bends$", "b1_curve, b2_curve, tol = bends[0], bends[1], 3 * bends[2]",
           ("tests/test_vision_identify.py",),
           "marker identity with the tolerance on the model's bend curve tripled"),
    Mutant("writer-not-atomic", "rig/data/_writer.py",
           r'tmp = path\.with_name\(f"\.\{path\.name\}\.tmp"\)', "tmp = path",
           ("tests/test_data_crash_safety.py",),
           "dataset files written straight to their final path instead of a temporary file and a rename"),
    Mutant("writer-no-timed-flush", "rig/data/_writer.py",
           r"\n\s*or time\.monotonic\(\) - self\._last_flush >= self\._flush_interval_s", "",
           ("tests/test_data_crash_safety.py",),
           "the 1 s timed flush of part files removed (only the row count flushes)"),
    Mutant("backlash-ci-over-n", "rig/analysis/_backlash.py",
           r"/ np\.sqrt\(gaps\.size\)", "/ gaps.size",
           ("tests/test_analysis_backlash_ci.py",),
           "the backlash 95 % interval divided by n instead of √n"),
    # The in-process twin runs the firmware's C (rig/sim/_firmware_twin.py): these mutate controller.c, and the
    # twin's library is rebuilt in the mutant's copy of the tree.
    Mutant("twin-watchdog-half-timeout", "firmware/rig_actuator/controller.c",
           r"if \(\(uint32_t\)\(c->now_ms - c->last_host_ms\) > c->watchdog_ms\)",
           "if ((uint32_t)(c->now_ms - c->last_host_ms) > c->watchdog_ms / 2)",
           ("tests/test_twin_watchdog.py",),
           "the twin's watchdog tripping at half its timeout"),
    Mutant("twin-watchdog-never", "firmware/rig_actuator/controller.c",
           r"if \(\(uint32_t\)\(c->now_ms - c->last_host_ms\) > c->watchdog_ms\)",
           "if ((uint32_t)(c->now_ms - c->last_host_ms) > 10u * c->watchdog_ms)",
           ("tests/test_twin_watchdog.py",),
           "the twin's watchdog ten times late"),
    Mutant("framing-crc-not-checked", "rig/hardware/_framing.py",
           r"if crc16\(body\[:-2\]\) != body\[-2\] \| \(body\[-1\] << 8\):", "if False:",
           ("tests/test_hardware_protocol.py", "tests/test_hardware_framing.py"),
           "the decoder accepting frames whose CRC is wrong"),
    Mutant("framing-runt-accepted", "rig/hardware/_framing.py",
           r"if len\(body\) < 4:", "if len(body) < 3:",
           ("tests/test_hardware_framing.py",),
           "a 3-byte runt decoded (type, seq and one byte taken for a CRC)"),
)


# --- hand-made firmware C mutants ----------------------------------------------------------------------------------
C_HAND: tuple[Mutant, ...] = (
    Mutant("c-watchdog-ge", "firmware/rig_actuator/controller.c",
           r"\(uint32_t\)\(c->now_ms - c->last_host_ms\) > c->watchdog_ms",
           "(uint32_t)(c->now_ms - c->last_host_ms) >= c->watchdog_ms", ("test_controller",),
           "watchdog `>` turned into `>=` (trips one tick early)"),
    Mutant("c-move-limit-off-by-one", "firmware/rig_actuator/controller.c",
           r"target_um < c->min_um \|\| target_um > c->max_um",
           "target_um < c->min_um || target_um > c->max_um + 1", ("test_controller",),
           "a MOVE 1 µm past the upper soft limit accepted"),
    Mutant("c-stall-window-doubled", "firmware/rig_actuator/controller.c",
           r"\(uint32_t\)\(c->now_ms - c->stall_since_ms\) >= RIG_STALL_MS",
           "(uint32_t)(c->now_ms - c->stall_since_ms) >= 2 * RIG_STALL_MS", ("test_controller",),
           "stall detected only after twice its window"),
    Mutant("c-stall-needs-full-drive", "firmware/rig_actuator/controller.c",
           r"c->output < RIG_STALL_OUTPUT && c->output > -RIG_STALL_OUTPUT",
           "c->output < 256 && c->output > -256", ("test_controller",),
           "stall threshold past full drive (a jam against an end stop never faults unless lagging)"),
    Mutant("c-parser-length-unchecked", "firmware/rig_actuator/protocol.c",
           r"else if \(n != \(uint8_t\)want\)", "else if (n < (uint8_t)want)", ("test_protocol",),
           "a command with a too long payload executed instead of BAD_LENGTH"),
    Mutant("c-crc-skipped", "firmware/rig_actuator/protocol.c",
           r"if \(crc != get_u16\(f \+ n - 2\)\) \{", "if (0 && crc != get_u16(f + n - 2)) {", ("test_protocol",),
           "frames with a wrong CRC executed"),
)


def copy_tree(dest: Path, rev: str | None = None) -> Path:
    """The working tree (or, with ``rev``, that commit's tree: the "before" runs) copied to ``dest``."""
    if rev is None:
        shutil.copytree(ROOT, dest, ignore=_COPY_IGNORE, dirs_exist_ok=True)
        return dest
    dest.mkdir(parents=True, exist_ok=True)
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev], capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)
    return dest


def _nice(nice: bool = True) -> list[str]:
    """The benchmark yields to the machine's other work. Inside a test run (nice=False) it does not: there a nice
    would only rank the mutant below the suite's own other tests, in the same scheduler group, and make it the
    suite's slowest path."""
    return ["nice", "-n", "19"] if nice and shutil.which("nice") else []


def run_hand(mutant: Mutant, timeout_s: float = 600.0, extra_pytest: tuple[str, ...] = (), nice: bool = True) -> dict:
    """Apply one Python mutant to a copy and run its tests there: killed when they fail (pytest exit 1)."""
    with tempfile.TemporaryDirectory(prefix="rig-mutant-") as tmp:
        root = copy_tree(Path(tmp) / "rig")
        mutant.apply(root)
        env = {**os.environ, "PYTHONPATH": str(root), "PYTHONDONTWRITEBYTECODE": "1"}
        cmd = [*_nice(nice), sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", "-p", "no:randomly",
               *extra_pytest, *mutant.tests]
        t0 = time.monotonic()
        try:
            proc = subprocess.run(cmd, cwd=root, env=env, capture_output=True, text=True, timeout=timeout_s)
            rc, tail = proc.returncode, (proc.stdout + proc.stderr).strip().splitlines()[-3:]
        except subprocess.TimeoutExpired:
            rc, tail = "timeout", []
    # exit 1: tests failed (killed); a timeout also counts as killed (the mutant hangs the tests); 0: survived;
    # anything else (collection error, usage) is a broken mutant, reported as such.
    status = {0: "survived", 1: "killed", "timeout": "killed"}.get(rc, "error")
    return {"name": mutant.name, "path": mutant.path, "why": mutant.why, "status": status, "returncode": rc,
            "seconds": round(time.monotonic() - t0, 2), "tail": tail}


C_TESTS = ("test_protocol", "test_controller", "fuzz_protocol")
#: Without the sanitizers a host test program builds several times faster; the mutants are logic changes that the
#: checks see without them (the sanitized build is `make -C firmware test`, run by tests/test_firmware_build.py).
FAST_CFLAGS = "CFLAGS=-std=gnu11 -O1 -g -Wall -Wextra -I../rig_actuator -I../sim"


def run_c(mutant: Mutant | None, timeout_s: float = 600.0, fuzz_iterations: int = 2000,
          make_args: tuple[str, ...] = (), programs: tuple[str, ...] | None = None, nice: bool = True) -> dict:
    """Apply one C mutant to a copy of firmware/, build its host test programs (ASan + UBSan) and run them there
    (None: the unmutated baseline, every program). Killed when a program fails; a build failure is an error."""
    with tempfile.TemporaryDirectory(prefix="rig-c-mutant-") as tmp:
        root = Path(tmp)
        shutil.copytree(ROOT / "firmware", root / "firmware", ignore=_COPY_IGNORE)
        if mutant is not None:
            mutant.apply(root)
        tests_dir = root / "firmware" / "tests"
        programs = mutant.tests if mutant is not None else (programs or C_TESTS)
        t0 = time.monotonic()
        rc, out, compiled = 0, "", True
        try:
            build = subprocess.run([*_nice(nice), "make", "-s", "-C", str(tests_dir), *make_args,
                                    *(f"build/{p}" for p in programs)],
                                   capture_output=True, text=True, timeout=timeout_s)
            out, compiled = build.stdout + build.stderr, build.returncode == 0
            for prog in programs if compiled else ():
                args = [str(fuzz_iterations)] if prog == "fuzz_protocol" else []
                run = subprocess.run([*_nice(nice), str(tests_dir / "build" / prog), *args], cwd=tests_dir,
                                     capture_output=True, text=True, timeout=timeout_s)
                out += run.stdout + run.stderr
                if run.returncode != 0:
                    rc = run.returncode
                    break
        except subprocess.TimeoutExpired:
            rc = "timeout"
    status = "error" if not compiled else ("survived" if rc == 0 else "killed")
    return {"name": mutant.name if mutant else "baseline", "why": mutant.why if mutant else "",
            "status": status, "returncode": rc, "seconds": round(time.monotonic() - t0, 2),
            "tail": out.strip().splitlines()[-4:]}


# --- mutmut over one module -------------------------------------------------------------------------------------
#: The modules mutation-tested, with their related tests (mutmut narrows these further, per mutated function).
MODULES: dict[str, tuple[str, ...]] = {
    "rig/hardware/_framing.py": ("tests/test_hardware_protocol.py", "tests/test_hardware_framing.py"),
    "rig/hardware/_messages.py": ("tests/test_hardware_messages.py", "tests/test_hardware_protocol.py",
                                  "tests/test_hardware_sim.py"),
    "rig/hardware/_serial_actuator.py": ("tests/test_serial_link.py", "tests/test_serial_actuator.py",
                                         "tests/test_hardware_sim.py", "tests/test_twin_watchdog.py"),
    "rig/sim/_actuator.py": ("tests/test_sim_transport.py", "tests/test_hardware_sim.py",
                             "tests/test_twin_watchdog.py"),
    "rig/vision/_identify.py": ("tests/test_vision_identify.py", "tests/test_vision_replay.py"),
    "rig/calibration/_plane.py": ("tests/test_plane_units.py", "tests/test_calibrate_plane.py"),
    "rig/run/_compare.py": ("tests/test_compare_units.py", "tests/test_run_plan.py", "tests/test_run_sim.py"),
    "rig/analysis/_compare.py": ("tests/test_compare_units.py", "tests/test_analysis_core.py"),
    "rig/data/_writer.py": ("tests/test_data_writer.py", "tests/test_data_dataset.py",
                            "tests/test_data_crash_safety.py"),
    "rig/data/_reader.py": ("tests/test_data_reader.py", "tests/test_data_dataset.py",
                            "tests/test_data_crash_safety.py"),
    "rig/analysis/_backlash.py": ("tests/test_analysis_backlash.py", "tests/test_analysis_core.py",
                                  "tests/test_analysis_backlash_ci.py"),
    "rig/analysis/_identify.py": ("tests/test_analysis_identify.py", "tests/test_analysis_core.py"),
}

#: Surviving mutmut mutants judged equivalent (no observable behaviour differs): (module, mutant) → (mutated line,
#: reason); the line is checked so that a renumbered mutant is not taken for another.
EQUIVALENT: dict[tuple[str, str], tuple[str, str]] = {}
try:
    from benchmarks._mutation_equivalents import EQUIVALENT  # noqa: F811  (kept apart: it is long)
except ImportError:
    pass


def _mutmut_cmd(explicit: str | None) -> list[str]:
    if explicit:
        return [explicit]
    exe = os.environ.get("RIG_MUTMUT") or shutil.which("mutmut")
    if exe:
        return [exe]
    raise SystemExit("rig: error: mutmut 3 is not installed; pip install 'rig[mutation]' (or pass --mutmut PATH)")


def _slug(module: str) -> str:
    return module.replace("/", "_").removesuffix(".py")


def run_mutmut(module: str, *, mutmut: str | None = None, workdir: Path | None = None,
               tests: tuple[str, ...] | None = None, keep: bool = False, rev: str | None = None) -> dict:
    """Every mutmut mutant of ``module`` against its related tests; statuses and the survivors' diffs.

    ``rev``: mutate that commit's tree with that commit's tests (related test files it does not have are left out).
    """
    cmd = _mutmut_cmd(mutmut)
    base = Path(workdir or tempfile.mkdtemp(prefix="rig-mutmut-"))
    root = base / _slug(module)
    if root.exists():
        shutil.rmtree(root)
    copy_tree(root, rev)
    tests = tuple(t for t in (tests or MODULES[module]) if (root / t).exists())
    also = sorted(p.name for p in ROOT.iterdir() if p.is_dir() and not p.name.startswith(".") and p.name != "rig")
    with open(root / "pyproject.toml", "a") as fh:
        fh.write("\n[tool.mutmut]\n"
                 f"source_paths = [{json.dumps(module)}]\n"
                 f"also_copy = {json.dumps(['rig', *also])}\n"
                 f"pytest_add_cli_args_test_selection = {json.dumps(list(tests))}\n"
                 'pytest_add_cli_args = ["-p", "no:cacheprovider", "-p", "no:timeout"]\n')
    env = {**os.environ, "PYTHONPATH": "", "PYTHONDONTWRITEBYTECODE": "1"}
    env.pop("PYTHONPATH")
    t0 = time.monotonic()
    run = subprocess.run([*_nice(), *cmd, "run", "--max-children", "1"], cwd=root, env=env,
                         capture_output=True, text=True)
    seconds = time.monotonic() - t0
    res = subprocess.run([*cmd, "results", "--all", "true"], cwd=root, env=env, capture_output=True, text=True)
    statuses = []
    for line in res.stdout.splitlines():
        m = re.match(r"\s*(\S+): (\S.*)$", line)
        if m and "__mutmut_" in m.group(1):
            statuses.append((m.group(1), m.group(2).strip()))
    diffs = _diffs(cmd, root, env, [n for n, st in statuses if st != "killed"])
    mutants = []
    for name, status in statuses:
        entry = {"name": name, "status": status}
        if status not in ("killed",):
            diff = [ln for ln in diffs[name].splitlines() if ln.startswith(("-", "+")) and
                    not ln.startswith(("---", "+++"))]
            entry["diff"] = diff
            plus = next((ln[1:].strip() for ln in diff if ln.startswith("+")), "")
            line, reason = EQUIVALENT.get((module, name.rsplit(".", 1)[-1]), ("", ""))
            if reason and line == plus and status == "survived":
                entry["status"], entry["equivalent"] = "equivalent", reason
        mutants.append(entry)
    counts: dict[str, int] = {}
    for e in mutants:
        counts[e["status"]] = counts.get(e["status"], 0) + 1
    result = {"module": module, "rev": rev or "working tree", "tests": list(tests), "seconds": round(seconds, 1), "mutants": len(mutants),
              "counts": counts, "score": _score(counts), "run_ok": run.returncode == 0,
              "run_tail": (run.stdout + run.stderr).strip().splitlines()[-3:], "details": mutants}
    if not keep:
        shutil.rmtree(base if workdir is None else root, ignore_errors=True)
    return result


_DIFFS_SCRIPT = """import json, sys
from mutmut.__main__ import find_mutant, get_diff_for_mutant
print(json.dumps({n: get_diff_for_mutant(n, path=find_mutant(n).path) for n in json.load(sys.stdin)}))
"""


def _diffs(cmd: list[str], root: Path, env: dict, names: list[str]) -> dict[str, str]:
    """Each mutant's diff: in one process with mutmut's own Python (a `mutmut show` per mutant costs a second
    each, minutes for a module), else one `show` at a time."""
    python = Path(cmd[0]).with_name("python")
    if names and python.exists():
        run = subprocess.run([str(python), "-c", _DIFFS_SCRIPT], cwd=root, env=env, input=json.dumps(names),
                             capture_output=True, text=True)
        if run.returncode == 0:
            return json.loads(run.stdout)
    return {n: subprocess.run([*cmd, "show", n], cwd=root, env=env, capture_output=True, text=True).stdout
            for n in names}


def _score(counts: dict) -> float | None:
    """Killed share of the non-equivalent mutants (timeouts count as killed: the tests noticed; 'no tests' and
    'suspicious' as survived: nothing caught them)."""
    killed = counts.get("killed", 0) + counts.get("timeout", 0)
    relevant = sum(v for k, v in counts.items() if k not in ("equivalent", "skipped"))
    return None if not relevant else round(killed / relevant, 4)


# --- the report ---------------------------------------------------------------------------------------------------
#: How each hand-made mutant fared before issue 15's tests.
HAND_BEFORE = {
    "identity-no-bend-direction-gate": "survived (issue 15)",
    "identity-bend-tolerance-tripled": "survived (issue 15)",
    "writer-not-atomic": "survived (issue 15)",
    "writer-no-timed-flush": "survived (issue 15)",
    "backlash-ci-over-n": "survived (issue 15)",
    "twin-watchdog-half-timeout": "survived (issue 15)",
    "twin-watchdog-never": "killed (tests/test_hardware_sim.py's upper bound)",
    "framing-crc-not-checked": "killed",
    "framing-runt-accepted": "survived (measured)",
    "baseline": "passes (the unmutated host tests)",
    "c-watchdog-ge": "killed (test_controller)",
    "c-move-limit-off-by-one": "killed (test_controller)",
    "c-stall-window-doubled": "survived (measured)",
    "c-stall-needs-full-drive": "survived (measured)",
    "c-parser-length-unchecked": "killed (test_protocol)",
    "c-crc-skipped": "killed (test_protocol)",
}


def classify(result: dict) -> dict:
    """Counts and score again with today's EQUIVALENT list (stored runs keep their raw statuses)."""
    for e in result["details"]:
        if e["status"] in ("survived", "equivalent"):
            plus = next((ln[1:].strip() for ln in e.get("diff", []) if ln.startswith("+")), "")
            line, reason = EQUIVALENT.get((result["module"], e["name"].rsplit(".", 1)[-1]), ("", ""))
            e["status"] = "equivalent" if reason and line == plus else "survived"
            if e["status"] == "equivalent":
                e["equivalent"] = reason
    counts: dict[str, int] = {}
    for e in result["details"]:
        counts[e["status"]] = counts.get(e["status"], 0) + 1
    return {**result, "counts": counts, "score": _score(counts)}


def write_report(results_dir: Path = RESULTS_DIR, out: Path = REPORT) -> str:
    """docs/mutation-report.md from the per-module JSON results (``before`` and ``after`` runs)."""
    rows, details, done = [], [], {}
    # after-first: a run kept from part way through (e.g. before the tests its survivors led to)
    for stage in ("before", "after-first", "after"):
        for f in sorted((results_dir / stage).glob("*.json")):
            r = classify(json.loads(f.read_text()))
            done.setdefault(stage, {})[r["module"]] = r["tests"]
            c = r["counts"]
            score = "" if r["score"] is None else f"{100 * r['score']:.1f} %"
            rows.append(f"| {stage} | `{r['module']}` | {r['mutants']} | {c.get('killed', 0) + c.get('timeout', 0)} | "
                        f"{c.get('survived', 0) + c.get('no tests', 0) + c.get('suspicious', 0)} | "
                        f"{c.get('equivalent', 0)} | {score} | "
                        f"{r['seconds']:.0f} s |")
            if stage == "after":
                for e in r["details"]:
                    if e["status"] in ("killed", "timeout"):
                        continue
                    diff = " / ".join(d.strip() for d in e.get("diff", []))[:160].replace("|", "\\|")
                    why = e.get("equivalent") or "SURVIVED: not yet caught"
                    details.append(f"| `{e['name'].split('.', 2)[-1]}` | {e['status']} | `{diff}` | {why} |")
    hand_rows = []
    for kind in ("hand", "c"):
        f = results_dir / f"{kind}.json"
        if f.exists():
            for r in json.loads(f.read_text())["results"]:
                before = HAND_BEFORE.get(r["name"], "")
                now = ("passes" if r["status"] == "survived" else "FAILS") if r["name"] == "baseline" else r["status"]
                hand_rows.append(f"| {kind} | `{r['name']}` | {r['why']} | {before} | {now} |")
    text = ["# Mutation report", "",
            "Generated by `python -m benchmarks.mutation report` from `benchmarks/mutation-results/` (mutmut 3, "
            "one module at a time, its related tests only; see docs/testing.md). *before*: the suite before issue "
            "15's tests; *after*: with them. Score = killed / (killed + survived), equivalent mutants excluded.",
            "", "| run | module | mutants | killed | survived | equivalent | score | time |",
            "|---|---|---|---|---|---|---|---|", *rows, "",
            "## What was covered", "",
            *[f"- `{m}`: " + "; ".join(f"{st} with {', '.join(done[st][m]) or 'no tests'}" for st in done
                                      if m in done[st]) for m in MODULES if any(m in d for d in done.values())],
            *[f"- `{m}`: not run" for m in MODULES if not any(m in d for d in done.values())], "",
            "## Hand-made mutants", "",
            "Python (`hand`, each against the tests named for it) and firmware C (`c`, the host test programs). "
            "*before*: with the suite before issue 15 (the issue's own finding, or measured as noted).", "",
            "| kind | mutant | bug | before | now |", "|---|---|---|---|---|", *hand_rows, "",
            "## Surviving and equivalent mutants (after)", "",
            "| mutant | status | change | why equivalent / what is missing |", "|---|---|---|---|", *details, ""]
    out.write_text("\n".join(text))
    return str(out)


# --- command line ---------------------------------------------------------------------------------------------------
def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.mutation", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    h = sub.add_parser("hand", help="the hand-made Python mutants (CI subset)")
    h.add_argument("--only", nargs="*")
    c = sub.add_parser("c", help="the hand-made firmware C mutants")
    c.add_argument("--only", nargs="*")
    c.add_argument("--make-arg", action="append", default=[], help="passed to make, e.g. CC=clang")
    c.add_argument("--fast", action="store_true", help="build without the sanitizers (what CI's subset does)")
    m = sub.add_parser("mutmut", help="mutmut over modules (benchmark)")
    m.add_argument("--module", nargs="*", default=list(MODULES))
    m.add_argument("--stage", default="after", choices=("before", "after"))
    m.add_argument("--rev", help="mutate this commit's tree with its own tests (the 'before' runs)")
    m.add_argument("--tests", nargs="*", help="related tests instead of the module's list (e.g. only the fast ones)")
    m.add_argument("--mutmut")
    m.add_argument("--workdir")
    m.add_argument("--keep", action="store_true",
                   help="keep the mutated copy (WORKDIR/<module>) to re-run single mutants with `mutmut run NAME`")
    sub.add_parser("report", help="write docs/mutation-report.md from the stored results")
    for s in (h, c, m):
        s.add_argument("--json", action="store_true", help="one JSON object on stdout")
    a = p.parse_args(argv)
    if a.cmd == "report":
        print(write_report())
        return 0
    results = []
    if a.cmd == "hand":
        for mut in HAND:
            if not a.only or mut.name in a.only:
                results.append(run_hand(mut))
                print(f"{results[-1]['status']:9s} {mut.name} ({results[-1]['seconds']} s)", file=sys.stderr)
        ok = all(r["status"] == "killed" for r in results)
    elif a.cmd == "c":
        make_args = (*((FAST_CFLAGS,) if a.fast else ()), *a.make_arg)
        results.append(run_c(None, make_args=make_args))
        for mut in C_HAND:
            if not a.only or mut.name in a.only:
                results.append(run_c(mut, make_args=make_args))
        for r in results:
            print(f"{r['status']:9s} {r['name']} ({r['seconds']} s)", file=sys.stderr)
        ok = results[0]["status"] == "survived" and all(r["status"] == "killed" for r in results[1:])
    else:
        ok = True
        for module in a.module:
            r = run_mutmut(module, mutmut=a.mutmut, workdir=Path(a.workdir) if a.workdir else None, rev=a.rev,
                           tests=tuple(a.tests) if a.tests else None, keep=a.keep)
            out = RESULTS_DIR / a.stage / f"{_slug(module)}.json"
            out.parent.mkdir(parents=True, exist_ok=True)
            out.write_text(json.dumps(r, indent=1, ensure_ascii=False) + "\n")
            print(f"{module}: {r['mutants']} mutants {r['counts']} score {r['score']} ({r['seconds']} s)",
                  file=sys.stderr)
            results.append({k: v for k, v in r.items() if k != "details"})
            ok &= r["run_ok"]
    if a.cmd in ("hand", "c") and not a.only:
        RESULTS_DIR.mkdir(parents=True, exist_ok=True)
        (RESULTS_DIR / f"{a.cmd}.json").write_text(json.dumps({"ok": ok, "results": results}, indent=1,
                                                             ensure_ascii=False) + "\n")
    if getattr(a, "json", False):
        print(json.dumps({"kind": a.cmd, "ok": ok, "results": results}))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
