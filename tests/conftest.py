import textwrap
from pathlib import Path

import numpy as np
import pytest

import qpsafe

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = ROOT / "configs"


def law_config(name: str) -> "qpsafe.Config":
    """A shipped set-up as the law's tests take it: without its ``[sensing]`` section, so that every
    guarded element has the arm file's size and the tests' own oracles (which size the elements so)
    agree with the controller. What ``[sensing]`` adds — each element grown by its β — is tested in
    tests/test_sim_sensing.py and, against the simulated MPL's truth, in tests/test_validate.py."""
    import dataclasses

    cfg = qpsafe.load_config(CONFIGS / (name if name.endswith(".toml") else f"{name}.toml"))
    return dataclasses.replace(cfg, sensing=None)


def law_config_file(tmp_path: Path, name: str) -> Path:
    """:func:`law_config` as a file (for what reads a set-up by path: fuzz cases, the CLI)."""
    src = CONFIGS / (name if name.endswith(".toml") else f"{name}.toml")
    out = tmp_path / src.name
    out.write_text(without_table(src.read_text(), "sensing"))
    return out


def without_table(text: str, name: str) -> str:
    """A set-up file's text with its ``[name]`` table (header to the next table) taken out, so that a
    test can declare its own."""
    head = f"\n[{name}]"
    i = text.index(head)
    j = text.find("\n[", i + len(head))
    return text[:i] + (text[j:] if j >= 0 else "\n")

BASE_TOML = """
[controller]
mode = "paper"
damping = 0.005

[fixtures]
slowdown_distance = 0.10
pushback_distance = 0.025
pushback_speed = 1.0

[workspace]
min = [0.0, -0.40, -0.50]
max = [0.60, 0.30, 0.25]

[[keepout]]
name = "head"
min = [-0.15, -0.02, -0.46]
max = [0.12, 0.28, -0.26]
"""


@pytest.fixture(scope="session")
def arm():
    return qpsafe.mpl_arm()


@pytest.fixture
def write_config(tmp_path):
    """Write a TOML text to a file and return its path."""

    def write(text: str, name: str = "setup.toml") -> Path:
        p = tmp_path / name
        p.write_text(textwrap.dedent(text))
        return p

    return write


@pytest.fixture
def base_config(write_config):
    return write_config(BASE_TOML)


@pytest.fixture(scope="session")
def seated():
    return qpsafe.load_config(CONFIGS / "seated.toml")


def random_q(arm, rng, n):
    return rng.uniform(arm.q_min, arm.q_max, size=(n, arm.nq))


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


# Under pytest-xdist (`make test`: -n auto --dist loadgroup) each of these files runs whole on one
# worker: they build into the checkout (the wheel into build/, the Coq proofs in proofs/), which two
# processes must not do at once, and their module fixtures (the wheel, the proofs' assumptions) are
# dear to make twice.
ONE_WORKER = {"test_packaging.py": "wheel-build", "test_proofs.py": "proof-build"}


def pytest_collection_modifyitems(config, items):
    if not config.pluginmanager.hasplugin("xdist"):
        return
    for item in items:
        group = ONE_WORKER.get(item.path.name)
        if group is not None:
            item.add_marker(pytest.mark.xdist_group(group))


def pytest_sessionfinish(session):
    """Under pytest-xdist (`make test` runs the suite on every core): a worker hands its QP figures
    (tests/qp_record.py) to the controlling process, which prints them for the whole suite."""
    workeroutput = getattr(session.config, "workeroutput", None)
    if workeroutput is not None:
        from . import qp_record

        workeroutput["qp_record"] = dict(qp_record.WORST)


@pytest.hookimpl(optionalhook=True)
def pytest_testnodedown(node, error):
    """pytest-xdist, in the controlling process: one worker's QP figures folded into the session's."""
    from . import qp_record

    qp_record.merge(getattr(node, "workeroutput", {}).get("qp_record", {}))


def pytest_terminal_summary(terminalreporter):
    """Print the largest constraint violations the QP tests recorded (tests/qp_record.py)."""
    from . import qp_record

    if qp_record.WORST["ticks checked"]:
        terminalreporter.write_sep("-", "QP mode: largest constraint violation seen by the tests")
        for k, v in qp_record.WORST.items():
            terminalreporter.write_line(f"{k}: {v:.3g}")


def unhurried(cfg):
    """The set-up with a 10 s solver time budget. Since the budget became a measurement only (QP
    ticks are pure functions of state, input and set-up), this changes no answer; kept so that
    tests which count paths state that they do not depend on the machine's load."""
    import dataclasses

    return dataclasses.replace(cfg, qp=dataclasses.replace(cfg.qp, time_budget=10.0))


@pytest.fixture(params=["check", "check_many"])
def through_check_many(request, monkeypatch):
    """Run a test's ``Checker.check`` calls as written, or each through ``Checker.check_many([tick])``
    (the campaigns' path: its vectorised screen, then check() on what it cannot clear), so that
    every known answer of the checker is the screen's too (modules use it as ``pytestmark``)."""
    if request.param == "check_many":
        from qpsafe.fuzz.invariants import Checker

        inner = Checker.check

        def via_many(self, tick, after=None):
            if after is not None or self.__dict__.get("_in_many"):      # check_many's own calls
                return inner(self, tick, after)
            self._in_many = True
            try:
                hits = self.check_many([tick])
            finally:
                self._in_many = False
            return hits[0][1] if hits else []

        monkeypatch.setattr(Checker, "check", via_many)
    return request.param
