"""Mutation testing of qpsafe's safety modules (``make mutate``; docs/mutation.md).

Each mutant is one small change of one safety module (a comparison's boundary or its negation,
an arithmetic operator, a constant, and/or, a removed min/max/abs/clip, a reduction or range that
skips its last element, a condition or a boolean return replaced by True/False, a halved
assignment, ...). It is written into a private copy of the tree and the module's own tests run
there (``pytest -x``, a per-mutant timeout): a failing test kills it, a mutant that survives is
listed. The shared working tree is never written: the copy is a snapshot of a commit
(``git archive``, default HEAD) or, with ``--worktree``, of the tracked and untracked files as
they are now, made in a temporary directory and deleted afterwards.

The modules, the tests that guard each, and the mutants marked equivalent (each with a one-line
reason) are listed in tools/mutation.toml, the one place to extend.

    python tools/mutate.py                      # every module of tools/mutation.toml, at HEAD
    python tools/mutate.py --module limits      # one module (a name of the toml file's targets)
    python tools/mutate.py --list --module monitor   # the mutants only, nothing run
    python tools/mutate.py --rev <commit>       # the suite and code as they were at a commit

Prints one line per mutant, the score per module, the survivors, and last
``mutation score: KILLED/TOTAL`` (equivalent mutants are not counted in TOTAL).
"""

from __future__ import annotations

import argparse
import ast
import copy
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import tomllib
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CONFIG = Path(__file__).resolve().parent / "mutation.toml"


# ---------------------------------------------------------------------------------------------
# mutants
# ---------------------------------------------------------------------------------------------

@dataclass
class Mutant:
    module: str          # path relative to the repository root
    function: str        # qualified name of the enclosing function ("<module>" at top level)
    line: int            # 1-based, in the snapshot
    text: str            # the original source line, stripped (the stable part of the mutant's key)
    change: str          # what was changed, e.g. "`<=` -> `<`"
    start: tuple[int, int]   # (line, byte column) of the replaced segment
    end: tuple[int, int]
    replacement: str
    lines: list[int] = field(default_factory=list)   # the lines a test must run to reach the mutant
    status: str = "pending"  # killed | survived | timeout | equivalent | invalid
    reason: str = ""         # why equivalent, or which test killed it
    seconds: float = 0.0

    @property
    def key(self) -> str:
        return f"{self.module}:{self.line} {self.function}: {self.change}"


CMP_SWAPS = {  # (boundary, negation)
    ast.Lt: (ast.LtE, ast.GtE), ast.LtE: (ast.Lt, ast.Gt), ast.Gt: (ast.GtE, ast.LtE),
    ast.GtE: (ast.Gt, ast.Lt), ast.Eq: (ast.NotEq,), ast.NotEq: (ast.Eq,), ast.Is: (ast.IsNot,),
    ast.IsNot: (ast.Is,), ast.In: (ast.NotIn,), ast.NotIn: (ast.In,),
}
BIN_SWAPS = {
    ast.Add: ast.Sub, ast.Sub: ast.Add, ast.Mult: ast.Div, ast.Div: ast.Mult, ast.FloorDiv: ast.Div,
    ast.Pow: ast.Mult, ast.Mod: ast.FloorDiv, ast.BitAnd: ast.BitOr, ast.BitOr: ast.BitAnd,
}
OP_TEXT = {
    ast.Lt: "<", ast.LtE: "<=", ast.Gt: ">", ast.GtE: ">=", ast.Eq: "==", ast.NotEq: "!=", ast.Is: "is",
    ast.IsNot: "is not", ast.In: "in", ast.NotIn: "not in", ast.Add: "+", ast.Sub: "-", ast.Mult: "*",
    ast.Div: "/", ast.FloorDiv: "//", ast.Pow: "**", ast.Mod: "%", ast.BitAnd: "&", ast.BitOr: "|",
    ast.And: "and", ast.Or: "or",
}
# calls whose removal keeps one argument: min(a, b) -> a and -> b, np.clip(x, lo, hi) -> x, abs(x) -> x
DROP_CALLS = {"min", "max", "abs", "np.minimum", "np.maximum", "np.clip", "np.abs", "np.fmin", "np.fmax"}
# reductions that can be made to skip their operand's last element: np.max(x) -> np.max(x[:-1])
REDUCTIONS = {"np.max", "np.min", "np.all", "np.any", "np.sum", "max", "min", "all", "any", "sum",
              "np.amax", "np.amin"}
REDUCTION_METHODS = {"max", "min", "all", "any", "sum"}
SKIP_CALL_PREFIXES = ("log.", "logging.", "warnings.", "print")


def _name(node: ast.AST) -> str:
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        return f"{_name(node.value)}.{node.attr}"
    return ""


def _src(node: ast.AST) -> str:
    return ast.unparse(node)


class _Finder(ast.NodeVisitor):
    """Walks one module and proposes (node, replacement, change) triples."""

    def __init__(self, want):
        self.want = want          # (qualname, line) -> bool
        self.stack: list[str] = []
        self.found: list[tuple[ast.AST, str, str, str, int]] = []   # (node, replacement, change, qualname, stmt line)
        self.bool_fn: list[bool] = []
        self.stmt: list[int] = [0]  # first line of the innermost statement being visited

    def visit(self, node):
        if isinstance(node, ast.stmt):
            self.stmt.append(node.lineno)
            try:
                return super().visit(node)
            finally:
                self.stmt.pop()
        return super().visit(node)

    # scope -----------------------------------------------------------------------------------
    def _qual(self) -> str:
        return ".".join(self.stack) or "<module>"

    def visit_ClassDef(self, node):
        self.stack.append(node.name)
        for b in node.body:
            if not _is_docstring(b):
                self.visit(b)
        self.stack.pop()

    def visit_FunctionDef(self, node):
        self.stack.append(node.name)
        ret = node.returns
        self.bool_fn.append(ret is not None and _src(ret) == "bool")
        for d in node.args.defaults + [d for d in node.args.kw_defaults if d is not None]:
            self.visit(d)
        for b in node.body:
            if not _is_docstring(b):
                self.visit(b)
        self.bool_fn.pop()
        self.stack.pop()

    visit_AsyncFunctionDef = visit_FunctionDef

    def visit_AnnAssign(self, node):         # the annotation is not code (from __future__ import annotations)
        if node.value is not None:
            self.visit(node.value)

    def visit_JoinedStr(self, node):         # f-strings: messages, not decisions
        return

    def visit_Raise(self, node):             # the exception's message
        return

    def visit_Assert(self, node):
        return

    def visit_ImportFrom(self, node):
        return

    def visit_Import(self, node):
        return

    def visit_Expr(self, node):              # a bare call: logging and the like are skipped
        if isinstance(node.value, ast.Call) and _name(node.value.func).startswith(SKIP_CALL_PREFIXES):
            return
        self.generic_visit(node)

    def _add(self, node, replacement: str, change: str):
        if self.want(self._qual(), node.lineno):
            self.found.append((node, replacement, change, self._qual(), self.stmt[-1]))

    # operators -------------------------------------------------------------------------------
    def visit_Compare(self, node):
        for i, op in enumerate(node.ops):
            for new in CMP_SWAPS.get(type(op), ()):
                m = copy.deepcopy(node)
                m.ops[i] = new()
                kind = "boundary" if new in (ast.Lt, ast.LtE, ast.Gt, ast.GtE) and \
                    {type(op), new} in ({ast.Lt, ast.LtE}, {ast.Gt, ast.GtE}) else "negation"
                self._add(node, _src(m), f"`{OP_TEXT[type(op)]}` -> `{OP_TEXT[new]}` ({kind})")
        self.generic_visit(node)

    def visit_BinOp(self, node):
        new = BIN_SWAPS.get(type(node.op))
        if new is not None:
            m = copy.deepcopy(node)
            m.op = new()
            self._add(node, _src(m), f"`{OP_TEXT[type(node.op)]}` -> `{OP_TEXT[new]}`")
        self.generic_visit(node)

    def visit_AugAssign(self, node):
        new = BIN_SWAPS.get(type(node.op))
        if new is not None:
            m = copy.deepcopy(node)
            m.op = new()
            self._add(node, _src(m), f"`{OP_TEXT[type(node.op)]}=` -> `{OP_TEXT[new]}=`")
        self.visit(node.value)

    def visit_BoolOp(self, node):
        new = ast.Or if isinstance(node.op, ast.And) else ast.And
        m = copy.deepcopy(node)
        m.op = new()
        self._add(node, _src(m), f"`{OP_TEXT[type(node.op)]}` -> `{OP_TEXT[new]}`")
        self.generic_visit(node)

    def visit_UnaryOp(self, node):
        if isinstance(node.op, (ast.Not, ast.USub, ast.Invert)):
            op = {ast.Not: "not ", ast.USub: "-", ast.Invert: "~"}[type(node.op)]
            self._add(node, _src(node.operand), f"`{op}x` -> `x`")
        if isinstance(node.op, ast.USub) and isinstance(node.operand, ast.Constant):
            return               # -1.0: the constant mutation below would double it
        self.generic_visit(node)

    def visit_Constant(self, node):
        v = node.value
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            return
        if isinstance(v, int):
            self._add(node, repr(v + 1), f"`{v}` -> `{v + 1}`")
            if v > 0:
                self._add(node, repr(v - 1), f"`{v}` -> `{v - 1}`")
        elif v == 0.0:
            self._add(node, "1.0", f"`{v!r}` -> `1.0`")
        else:
            self._add(node, repr(v * 0.5), f"`{v!r}` -> `{v * 0.5!r}`")

    # calls -----------------------------------------------------------------------------------
    def visit_Call(self, node):
        fn = _name(node.func)
        if fn.startswith(SKIP_CALL_PREFIXES):
            return
        if fn in DROP_CALLS and node.args and not node.keywords:
            keep = node.args[:1] if fn in ("np.clip", "abs", "np.abs") else node.args
            for i, a in enumerate(keep):
                if isinstance(a, ast.Starred):
                    continue
                self._add(node, f"({_src(a)})", f"`{fn}(...)` -> argument {i + 1}")
        if fn in REDUCTIONS and node.args and not isinstance(node.args[0], (ast.Starred, ast.GeneratorExp)):
            m = copy.deepcopy(node)
            m.args[0] = ast.Subscript(m.args[0], ast.Slice(None, ast.Constant(-1)), ast.Load())
            self._add(node, _src(m), f"`{fn}(x)` -> `{fn}(x[:-1])`")
        if isinstance(node.func, ast.Attribute) and node.func.attr in REDUCTION_METHODS \
                and _name(node.func.value) not in ("np", "math", "numpy"):
            m = copy.deepcopy(node)
            m.func.value = ast.Subscript(m.func.value, ast.Slice(None, ast.Constant(-1)), ast.Load())
            self._add(node, _src(m), f"`x.{node.func.attr}()` -> `x[:-1].{node.func.attr}()`")
        if fn == "range" and node.args:
            m = copy.deepcopy(node)
            last = m.args[-1] if len(m.args) <= 2 else m.args[1]
            idx = m.args.index(last)
            m.args[idx] = ast.BinOp(last, ast.Sub(), ast.Constant(1))
            self._add(node, _src(m), "`range(.., n)` -> `range(.., n - 1)`")
        for i, a in enumerate(node.args):
            if isinstance(a, ast.Starred):
                m = copy.deepcopy(node)
                m.args[i].value = ast.Subscript(m.args[i].value, ast.Slice(None, ast.Constant(-1)), ast.Load())
                self._add(node, _src(m), "`f(*x)` -> `f(*x[:-1])`")
        self.generic_visit(node)

    def visit_Subscript(self, node):
        s = node.slice
        if isinstance(s, ast.Slice) and s.step is None:
            for part, name in ((s.lower, "lower"), (s.upper, "upper")):
                if part is None:
                    continue
                m = copy.deepcopy(node)
                bumped = ast.BinOp(copy.deepcopy(part), ast.Add() if name == "lower" else ast.Sub(),
                                   ast.Constant(1))
                setattr(m.slice, name, bumped)
                self._add(node, _src(m), f"slice {name} bound {'+' if name == 'lower' else '-'} 1")
        self.generic_visit(node)

    # statements ------------------------------------------------------------------------------
    def visit_If(self, node):
        for const in ("True", "False"):
            self._add(node.test, const, f"`if` condition -> `{const}`")
        self.generic_visit(node)

    def visit_IfExp(self, node):
        for const in ("True", "False"):
            self._add(node.test, const, f"conditional expression's test -> `{const}`")
        self.generic_visit(node)

    def visit_While(self, node):
        self._add(node.test, "False", "`while` condition -> `False`")
        self.generic_visit(node)

    def visit_Return(self, node):
        v = node.value
        if v is not None and (self.bool_fn and self.bool_fn[-1] or isinstance(v, (ast.Compare, ast.BoolOp))):
            if not (isinstance(v, ast.Constant) and isinstance(v.value, bool)):
                for const in ("True", "False"):
                    self._add(v, const, f"`return` value -> `{const}`")
        self.generic_visit(node)

    def visit_Assign(self, node):
        if isinstance(node.value, ast.BinOp) and len(node.targets) == 1:
            self._add(node.value, f"0.5 * ({_src(node.value)})", "assigned value halved (`0.5 * (...)`)")
        self.generic_visit(node)


def _is_docstring(stmt: ast.stmt) -> bool:
    return isinstance(stmt, ast.Expr) and isinstance(stmt.value, ast.Constant) and isinstance(stmt.value.value, str)


def _replace(lines: list[bytes], start: tuple[int, int], end: tuple[int, int], text: str) -> str:
    """The module's source with bytes [start, end) replaced (ast columns are UTF-8 byte offsets)."""
    (l0, c0), (l1, c1) = start, end
    head = b"".join(lines[: l0 - 1]) + lines[l0 - 1][:c0]
    tail = lines[l1 - 1][c1:] + b"".join(lines[l1:])
    return (head + text.encode() + tail).decode()


def mutants_of(root: Path, target: dict) -> list[Mutant]:
    """Every mutant of one target (a [[target]] table of mutation.toml) in the tree at root."""
    rel = target["module"]
    raw = (root / rel).read_bytes()
    source = raw.decode()
    tree = ast.parse(source)
    lines = raw.splitlines(keepends=True)
    text_lines = source.splitlines()
    functions = target.get("functions")
    skip = set(target.get("skip_functions", []))
    also = tuple(target.get("lines", []))             # source lines (stripped, by prefix) mutated as well
    skip_lines = tuple(target.get("skip_lines", []))  # source lines (stripped, by prefix) not mutated

    def want(qual: str, line: int) -> bool:
        text = text_lines[line - 1]
        if "pragma: no mutate" in text or (skip_lines and text.strip().startswith(skip_lines)):
            return False
        if also and text.strip().startswith(also):
            return True
        if any(qual == s or qual.startswith(s + ".") for s in skip):
            return False
        return functions is None or any(qual == f or qual.startswith(f + ".") for f in functions)

    finder = _Finder(want)
    finder.visit(tree)
    base = ast.dump(tree)
    out, seen = [], set()
    for node, repl, change, qual, stmt_line in finder.found:
        start, end = (node.lineno, node.col_offset), (node.end_lineno, node.end_col_offset)
        wrapped = repl if isinstance(node, ast.stmt) else f"({repl})"
        try:
            new = _replace(lines, start, end, wrapped)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")      # e.g. "'float' object is not subscriptable"
                new_tree = ast.parse(new)
                compile(new_tree, rel, "exec")
        except SyntaxError:
            continue
        dump = ast.dump(new_tree)
        if dump == base or dump in seen:         # a no-op, or the same program as another mutant
            continue
        seen.add(dump)
        same = sum(1 for o in out if (o.function, o.line, o.change.split(" #")[0]) == (qual, node.lineno, change))
        if same:                                 # the same change again on this line: number them
            change = f"{change} #{same + 1}"
        out.append(Mutant(rel, qual, node.lineno, text_lines[node.lineno - 1].strip(), change, start, end,
                          wrapped, lines=list(range(min(stmt_line or node.lineno, node.lineno), node.end_lineno + 1))))
    return out


# ---------------------------------------------------------------------------------------------
# snapshots and runs
# ---------------------------------------------------------------------------------------------

def _sha256(path: Path) -> str:
    import hashlib

    return hashlib.sha256(path.read_bytes()).hexdigest()


def git(*args: str) -> str:
    return subprocess.run(["git", *args], cwd=ROOT, check=True, capture_output=True, text=True).stdout


def snapshot(dest: Path, rev: str | None) -> str:
    """Copy the tree into dest: the commit rev (git archive), or the working tree's files (rev None)."""
    if rev is not None:
        commit = git("rev-parse", rev).strip()
        data = subprocess.run(["git", "archive", commit], cwd=ROOT, check=True, capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", str(dest)], input=data, check=True)
        return commit
    files = git("ls-files", "-z", "--cached", "--others", "--exclude-standard").split("\0")
    for f in filter(None, files):
        src = ROOT / f
        if src.is_symlink():                     # (tracked links, e.g. package data pointing up)
            (dest / f).parent.mkdir(parents=True, exist_ok=True)
            os.symlink(os.readlink(src), dest / f)
        elif src.is_file():
            (dest / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / f)
    head = git("rev-parse", "HEAD").strip()
    dirty = bool(git("status", "--porcelain", "--untracked-files=no").strip())
    return head + ("+working-tree-changes" if dirty else "")


def carry_native(dest: Path) -> str:
    """The compiled tick (qpsafe._native, a build product git does not hold) copied into the snapshot
    when the checkout has one built from the snapshot's own C++ (native/ byte for byte), so that the
    tests of the compiled paths run on the mutated Python around them; else nothing (those tests then
    fail on the clean tree and the target is skipped, as it says)."""
    built = sorted((ROOT / "qpsafe").glob("_native.*.so"))
    if not built:
        return "no compiled tick in the checkout"
    here = {p.relative_to(ROOT): p.read_bytes() for p in (ROOT / "native").glob("*") if p.is_file()}
    there = {p.relative_to(dest): p.read_bytes() for p in (dest / "native").glob("*") if p.is_file()}
    if here != there:
        return "the checkout's compiled tick is from other C++ than the snapshot's: not copied"
    for so in built:
        shutil.copy2(so, dest / "qpsafe" / so.name)
    return f"the checkout's compiled tick copied ({built[0].name})"


def _env(copy_root: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(copy_root)
    env["PYTHONDONTWRITEBYTECODE"] = "1"      # no .pyc: a stale one could hide the mutated source
    env["PYTHONHASHSEED"] = "0"
    env.pop("PYTEST_ADDOPTS", None)
    return env


def pytest_cmd(tests: list[str], extra: list[str]) -> list[str]:
    return [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", "-p", "no:randomly",
            "-p", "no:random_order", "--no-header", "-W", "ignore", *extra, *tests]


# The heavy libraries are imported once here and every test run is a fork of this process with a
# fresh interpreter state for qpsafe and the tests (neither is imported before the fork), which
# saves ~2 s of imports per mutant. QPSAFE_MUTATE_SUBPROCESS=1 runs a new interpreter instead.
PRELOAD = ("numpy", "scipy.linalg", "scipy.linalg.lapack", "pinocchio", "proxsuite", "qpsolvers", "hypothesis",
           "pytest", "matplotlib", "matplotlib.pyplot", "tomllib")
FORK = hasattr(os, "fork") and os.environ.get("QPSAFE_MUTATE_SUBPROCESS") != "1"


def _preload() -> None:
    import importlib

    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")    # before numpy: no BLAS threads across fork
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("MPLBACKEND", "Agg")
    sys.dont_write_bytecode = True
    for name in PRELOAD:
        try:
            importlib.import_module(name)
        except ImportError:
            pass
    for name in ("daqp", "osqp", "quadprog"):
        try:
            importlib.import_module(name)
        except ImportError:
            pass
    assert not any(k == "qpsafe" or k.startswith(("qpsafe.", "tests")) for k in sys.modules)


class _FirstFailure:
    """pytest plugin (in the forked child): remembers the first failing test and where qpsafe came from."""

    def __init__(self, out: Path):
        self.out, self.first = out, ""

    def pytest_runtest_logreport(self, report):
        if report.failed and not self.first:
            self.first = report.nodeid

    def pytest_collectreport(self, report):
        if report.failed and not self.first:
            self.first = f"collecting {report.nodeid}"

    def pytest_sessionfinish(self, session, exitstatus):
        mod = sys.modules.get("qpsafe")
        self.out.write_text(json.dumps({"first": self.first, "qpsafe": getattr(mod, "__file__", "")}))


class _LineCoverage:
    """pytest plugin for the clean run: which lines of the target module each test runs.

    Lines run while a test's fixtures are set up count for every test of that file (a module or
    session fixture is made once, for the first test that needs it); lines run at import or
    collection (module level, class bodies, default arguments) count for every test ("*").
    coverage.py's C tracer (the ``mutate`` extra) when installed, else a sys.settrace tracer.
    """

    def __init__(self, target: str):
        self.target = os.path.realpath(target)
        self.where = "*"
        self.lines: dict[str, set[int]] = {"*": set()}
        self.order: list[str] = []
        self.seconds: dict[str, float] = {}     # each test's setup + call + teardown time in this run
        self.cov = None
        try:
            import coverage

            self.cov = coverage.Coverage(data_file=None, include=[self.target], branch=False)
        except ImportError:
            pass
        # started now, before pytest loads conftest.py (which imports qpsafe): import-time lines count
        if self.cov is not None:
            self.cov.start()
            self.cov.switch_context("*")
        else:
            sys.settrace(self._global)

    def _local(self, frame, event, arg):
        if event == "line":
            self.lines.setdefault(self.where, set()).add(frame.f_lineno)
        return self._local

    def _global(self, frame, event, arg):
        if frame.f_code.co_filename == self.target or os.path.realpath(frame.f_code.co_filename) == self.target:
            self.lines.setdefault(self.where, set()).add(frame.f_lineno)
            return self._local
        return None

    def _at(self, where: str) -> None:
        self.where = where
        if self.cov is not None:
            self.cov.switch_context(where)

    def pytest_runtest_setup(self, item):
        self._at(item.nodeid.split("::")[0] + "::*")
        self.order.append(item.nodeid)

    def pytest_runtest_call(self, item):
        self._at(item.nodeid)

    def pytest_runtest_teardown(self, item):
        self._at(item.nodeid.split("::")[0] + "::*")

    def pytest_runtest_logfinish(self, nodeid, location):
        self._at("*")

    def pytest_runtest_logreport(self, report):
        self.seconds[report.nodeid] = self.seconds.get(report.nodeid, 0.0) + report.duration

    def pytest_sessionfinish(self, session, exitstatus):
        if self.cov is not None:
            self.cov.stop()
            data = self.cov.get_data()
            for f in data.measured_files():
                if os.path.realpath(f) != self.target:
                    continue
                for line, contexts in data.contexts_by_lineno(f).items():
                    for c in contexts:
                        self.lines.setdefault(c or "*", set()).add(line)
        else:
            sys.settrace(None)
        (Path(session.config.rootpath) / ".mutation-coverage.json").write_text(json.dumps(
            {"order": self.order, "seconds": self.seconds, "lines": {k: sorted(v) for k, v in self.lines.items()}}))


def select_tests(cov: dict, lines: list[int], all_tests: list[str], fastest_first: bool = False) -> list[str] | None:
    """The tests that run any of these lines (in the clean run's order, or with fastest_first the
    quickest of the clean run first); all of them for a line run at import; [] when none does; None
    when the coverage is unknown."""
    if not cov:
        return None
    want = set(lines)
    if want & set(cov["lines"].get("*", ())):
        if not fastest_first:
            return list(all_tests)
        chosen = list(cov["order"])
    else:
        files = {k[:-3] for k, v in cov["lines"].items() if k.endswith("::*") and want & set(v)}
        hit = {k for k, v in cov["lines"].items() if not k.endswith("*") and want & set(v)}
        chosen = [t for t in cov["order"] if t in hit or t.split("::")[0] in files]
    if fastest_first:
        secs = cov.get("seconds", {})
        chosen.sort(key=lambda t: secs.get(t, 0.0))      # stable: ties keep the clean run's order
    return chosen


class Run:
    """One pytest run in a copy of the tree, started now (a fork of this process, or a subprocess)."""

    def __init__(self, copy_root: Path, tests: list[str], timeout: float, extra: list[str],
                 coverage_of: str | None = None):
        self.root, self.tests = copy_root, tests
        self.t0 = time.perf_counter()
        self.deadline = time.monotonic() + timeout
        self.report = copy_root / ".mutation-report.json"
        self.report.unlink(missing_ok=True)
        self.log = copy_root / ".mutation-pytest.log"
        args = pytest_cmd(tests, extra)
        if not FORK:
            with open(self.log, "w") as fh:
                self.proc = subprocess.Popen(args, cwd=copy_root, env=_env(copy_root), stdout=fh,
                                             stderr=subprocess.STDOUT)
            return
        self.proc = None
        pid = os.fork()
        if pid == 0:                                   # the child: run pytest in the copy, never return
            code = 3
            try:
                fd = os.open(self.log, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
                os.dup2(fd, 1)
                os.dup2(fd, 2)
                os.chdir(copy_root)
                sys.path.insert(0, str(copy_root))
                os.environ["PYTHONPATH"] = str(copy_root)
                os.environ["PYTHONHASHSEED"] = "0"
                import pytest

                plugins = [_FirstFailure(self.report)]
                if coverage_of:
                    plugins.append(_LineCoverage(str(copy_root / coverage_of)))
                code = int(pytest.main(args[3:], plugins=plugins))
            except BaseException:                      # noqa: BLE001 — report and leave
                import traceback

                traceback.print_exc()
            finally:
                sys.stdout.flush()
                sys.stderr.flush()
                os._exit(code)
        self.pid = pid

    def _poll(self) -> int | None:
        if self.proc is not None:
            return self.proc.poll()
        done, status = os.waitpid(self.pid, os.WNOHANG)
        return os.waitstatus_to_exitcode(status) if done else None

    def _kill(self) -> None:
        if self.proc is not None:
            self.proc.kill()
            self.proc.wait()
        else:
            os.kill(self.pid, 9)
            os.waitpid(self.pid, 0)

    def result(self) -> tuple[str, float, str] | None:
        """None while running, else (killed | survived | timeout, seconds, the first failing test)."""
        rc = self._poll()
        secs = time.perf_counter() - self.t0
        if rc is None:
            if time.monotonic() <= self.deadline:
                return None
            self._kill()
            return "timeout", secs, ""
        if self.proc is not None:                   # subprocess: read the summary lines
            out = self.log.read_text(errors="replace").strip().splitlines()
            first = next((ln.split(" ", 1)[1].split(" - ")[0] for ln in out
                          if ln.startswith(("FAILED ", "ERROR "))), "")
        else:
            info = json.loads(self.report.read_text()) if self.report.exists() else {"first": "", "qpsafe": ""}
            first, origin = info["first"], info["qpsafe"]
            if origin and not Path(origin).resolve().is_relative_to(self.root.resolve()):
                raise RuntimeError(f"the tests imported qpsafe from {origin}, not from the copy")
        if rc == 5:
            raise RuntimeError(f"no tests collected: {' '.join(self.tests)}")
        return ("survived" if rc == 0 else "killed"), secs, first or f"pytest exit {rc}"


def run_tests(copy_root: Path, tests: list[str], timeout: float, extra: list[str],
              coverage_of: str | None = None) -> tuple[str, float, str]:
    run = Run(copy_root, tests, timeout, extra, coverage_of)
    try:
        while (res := run.result()) is None:
            time.sleep(0.05)
    except BaseException:                       # (SIGTERM, ^C): the child goes too
        run._kill()
        raise
    return res


def _worker_copy(base: Path) -> Path:
    d = Path(tempfile.mkdtemp(prefix="qpsafe-mutant-"))
    shutil.copytree(base, d, symlinks=True, dirs_exist_ok=True,
                    ignore=shutil.ignore_patterns("__pycache__", ".hypothesis"))
    return d


def start_mutant(work: Path, m: Mutant, tests: list[str], timeout: float, extra: list[str]) -> tuple[Run, bytes]:
    """Write the mutant into the worker's copy and start its tests; the original bytes to restore."""
    path = work / m.module
    original = path.read_bytes()
    path.write_text(_replace(original.splitlines(keepends=True), m.start, m.end, m.replacement))
    try:
        return Run(work, tests, timeout, extra), original
    except BaseException:
        path.write_bytes(original)
        raise


# ---------------------------------------------------------------------------------------------

def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--module", action="append", help="a target name of tools/mutation.toml (repeatable)")
    src = ap.add_mutually_exclusive_group()
    src.add_argument("--rev", default="HEAD", help="the commit to snapshot (default HEAD)")
    src.add_argument("--worktree", action="store_true", help="snapshot the working tree's files as they are now")
    ap.add_argument("--jobs", "-j", type=int, default=1, help="mutants run at once (default 1)")
    ap.add_argument("--list", action="store_true", help="list the mutants, run nothing")
    ap.add_argument("--function", action="append", help="only the mutants of this qualified name (repeatable; "
                    "'<module>' for module level): a part of a target, this run only")
    ap.add_argument("--file-order", action="store_true", help="run each mutant's tests in the clean run's "
                    "order (default: the quickest of the clean run first, once the clean tree passes in that order)")
    ap.add_argument("--fail-under", type=float, default=0.0, help="exit 1 if the score (%%) is below this")
    ap.add_argument("--json", type=Path, help="write every mutant's outcome to this file (after each mutant, and at the end)")
    ap.add_argument("--config", type=Path, default=CONFIG)
    ap.add_argument("--resume", type=Path, help="a --json file of an earlier run: its killed mutants of a module "
                    "whose source is byte-identical in this snapshot are not run again (the others are)")
    args = ap.parse_args(argv)
    import signal

    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))   # clean up the copies on a kill
    if FORK and not args.list:
        _preload()

    cfg = tomllib.loads(args.config.read_text())
    targets = cfg["target"]
    if args.module:
        unknown = set(args.module) - {t["name"] for t in targets}
        if unknown:
            ap.error(f"unknown module {', '.join(sorted(unknown))}; known: {', '.join(t['name'] for t in targets)}")
        targets = [t for t in targets if t["name"] in args.module]
    equivalent = {(e["module"], e["function"], e["line"], e["change"]): e["reason"] for e in cfg.get("equivalent", [])}
    base_extra = cfg.get("pytest_args", [])

    base = Path(tempfile.mkdtemp(prefix="qpsafe-mutation-"))
    workers: list[Path] = []
    try:
        commit = snapshot(base, None if args.worktree else args.rev)
        print(f"mutation testing of the tree at {commit} (a private copy; the working tree is not touched); "
              f"{carry_native(base)}", flush=True)
        all_mutants: list[Mutant] = []
        per_target: list[tuple[dict, list[Mutant]]] = []
        prior = json.loads(args.resume.read_text()) if args.resume else {}
        if "+" in prior.get("commit", "+") and "sources" not in prior:
            prior = {}                    # a working-tree snapshot without its modules' hashes: not comparable
        prior_killed: dict[str, dict] = {}
        for pm in prior.get("mutants", []):
            if pm["status"] in ("killed", "timeout"):
                prior_killed.setdefault(pm["module"], {})[(pm["function"], pm["text"], pm["change"])] = pm["reason"]
        for t in targets:
            if not (base / t["module"]).exists():
                print(f"{t['name']}: {t['module']} is not in this tree, skipped", flush=True)
                continue
            ms = mutants_of(base, t)
            if args.function:        # this run only: the mutants of these functions (and what they contain)
                ms = [m for m in ms if any(m.function == f or m.function.startswith(f + ".") for f in args.function)]
            used = set()
            for m in ms:
                k = (m.module, m.function, m.text, m.change)
                if k in equivalent:
                    m.status, m.reason = "equivalent", equivalent[k]
                    used.add(k)
            if prior.get("commit") and t["module"] in prior_killed:
                if t["module"] in prior.get("sources", {}):     # the module's bytes as that run mutated them
                    same = prior["sources"][t["module"]] == _sha256(base / t["module"])
                else:
                    old = subprocess.run(["git", "show", f"{prior['commit']}:{t['module']}"], cwd=ROOT,
                                         capture_output=True).stdout
                    same = old == (base / t["module"]).read_bytes()
                if same:
                    for m in ms:
                        why = prior_killed[t["module"]].get((m.function, m.text, m.change))
                        if m.status == "pending" and why is not None:
                            m.status, m.reason = "killed", f"{why} (in {prior['commit'][:10]})"
                else:
                    print(f"{t['name']}: {t['module']} differs from {prior['commit'][:10]}: every mutant runs", flush=True)
            per_target.append((t, ms))
            all_mutants += ms
        if args.list:
            for t, ms in per_target:
                print(f"== {t['name']} ({t['module']}): {len(ms)} mutants")
                for m in ms:
                    print(f"  {m.key}    {m.text}" + (f"    [equivalent: {m.reason}]" if m.status == "equivalent" else ""))
            return 0

        def save_json() -> None:
            """Every mutant's outcome so far (pending ones too): also after each mutant, so that a run
            stopped half-way can be resumed (--resume) without re-running what it killed."""
            if not args.json:
                return
            args.json.parent.mkdir(parents=True, exist_ok=True)
            tmp = args.json.with_name(args.json.name + ".tmp")
            tmp.write_text(json.dumps({"commit": commit, "sources": {
                t["module"]: _sha256(base / t["module"]) for t, _ in per_target}, "mutants": [
                {k: v for k, v in asdict(m).items() if k not in ("start", "end")} for m in all_mutants]}, indent=1))
            tmp.replace(args.json)

        workers = [_worker_copy(base) for _ in range(max(1, args.jobs))]
        for t, ms in per_target:
            tests = t["tests"]
            missing = [x for x in tests if not (base / x.split("::")[0]).exists()]
            if missing:
                print(f"{t['name']}: test files missing in this tree: {', '.join(missing)}", flush=True)
                tests = [x for x in tests if x not in missing]
            cov_file = workers[0] / ".mutation-coverage.json"
            cov_file.unlink(missing_ok=True)
            extra = base_extra + [a for d in t.get("deselect", []) for a in ("--deselect", d)]
            status, secs, why = run_tests(workers[0], tests, 3600, extra, coverage_of=None if not FORK else t["module"])
            cov = json.loads(cov_file.read_text()) if cov_file.exists() else {}
            if status != "survived":
                print(f"{t['name']}: the unmutated tree fails its tests ({status}: {why}); module skipped",
                      flush=True)
                for m in ms:
                    if m.status == "pending":
                        m.status, m.reason = "invalid", "the unmutated tree fails these tests"
                continue
            timeout = 3.0 * secs + 30.0
            todo = [m for m in ms if m.status == "pending"]
            fastest = not args.file_order and bool(cov) and bool(todo)
            if fastest:                  # the quick tests first (-x stops at the first failure); the
                ordered = select_tests({**cov, "lines": {"*": [0]}}, [0], tests, fastest_first=True)
                if ordered != cov["order"]:  # order must not matter: the clean tree passes in it too
                    st2, secs2, why2 = run_tests(workers[0], ordered, 3600, extra)
                    if st2 != "survived":
                        print(f"{t['name']}: the unmutated tree fails its tests run quickest first ({st2}: {why2}): "
                              "an order-dependent test; the mutants run in file order", flush=True)
                        fastest = False
            n_eq = sum(m.status == "equivalent" for m in ms)
            print(f"== {t['name']} ({t['module']}): {len(ms)} mutants, {n_eq} marked equivalent, "
                  f"{len(ms) - len(todo) - n_eq} killed in the resumed run; tests {' '.join(tests)} (clean run {secs:.1f} s, timeout {timeout:.0f} s"
                  f"{', quickest first' if fastest else ''})",
                  flush=True)
            free = list(workers)
            done = 0
            queue = list(todo)
            running: list[tuple[Path, Mutant, Run, bytes]] = []
            try:
                while queue or running:
                    while queue and free:
                        m = queue.pop(0)
                        chosen = select_tests(cov, m.lines, tests, fastest_first=fastest)
                        if chosen == []:
                            m.status, m.reason = "survived", "no test runs this line"
                            done += 1
                            print(f"  [{done:4d}/{len(todo)}] survived  (no test runs it) {m.key}   {m.text[:60]}",
                                  flush=True)
                            continue
                        w = free.pop()
                        run, original = start_mutant(w, m, chosen or tests, timeout, extra)
                        running.append((w, m, run, original))
                    time.sleep(0.05)
                    for item in list(running):
                        w, m, run, original = item
                        res = run.result()
                        if res is None:
                            continue
                        running.remove(item)
                        (w / m.module).write_bytes(original)
                        free.append(w)
                        m.status, m.seconds, m.reason = res
                        save_json()
                        done += 1
                        print(f"  [{done:4d}/{len(todo)}] {m.status:8s} {m.seconds:5.1f}s {m.key}   {m.text[:60]}"
                              + (f"   <- {m.reason}" if m.status == "killed" else ""), flush=True)
            finally:
                for w, m, run, original in running:
                    run._kill()
                    (w / m.module).write_bytes(original)
        # ---- summary
        print()
        killed_all = total_all = 0
        for t, ms in per_target:
            k = sum(m.status in ("killed", "timeout") for m in ms)
            tot = sum(m.status in ("killed", "timeout", "survived") for m in ms)
            eq = sum(m.status == "equivalent" for m in ms)
            killed_all += k
            total_all += tot
            pct = 100.0 * k / tot if tot else 100.0
            print(f"{t['name']:>12s} {t['module']:<28s} killed {k:4d}/{tot:<4d} ({pct:5.1f} %), {eq} equivalent")
        survivors = [m for m in all_mutants if m.status == "survived"]
        if survivors:
            print("\nsurvivors:")
            for m in survivors:
                print(f"  {m.key}\n      {m.text}")
        eqs = [m for m in all_mutants if m.status == "equivalent"]
        if eqs:
            print("\nequivalent (tools/mutation.toml):")
            for m in eqs:
                print(f"  {m.key}: {m.reason}")
        score = 100.0 * killed_all / total_all if total_all else 100.0
        print(f"\nsnapshot {commit}")
        print(f"mutation score: {killed_all}/{total_all} ({score:.1f} %)", flush=True)
        save_json()
        return 1 if score < args.fail_under else 0
    finally:
        for d in [base, *workers]:
            shutil.rmtree(d, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
