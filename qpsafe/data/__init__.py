"""Package data: the shipped set-ups, arm files, command scripts and the monitor's proven constants.

In the source tree ``qpsafe/data/configs`` is a link to the top-level ``configs/`` and
``qpsafe/data/constants.toml`` a link to ``proofs/constants.toml`` (one source of truth: the
files the README's commands, the Coq proofs and their binding test read). A built wheel holds real
copies (``tests/test_packaging.py`` checks), so an installed ``qpsafe`` never reads the checkout.

Name resolution (docs/config.md, "Shipped set-ups"): a set-up or command-script argument that names
an existing file is that file; otherwise a bare name (``seated``) or a path under ``configs/``
(``configs/seated.toml``) that does not exist in the working directory is the shipped one.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

ROOT = Path(str(resources.files(__name__)))   # a plain directory: wheels install unzipped
CONFIGS = ROOT / "configs"
CONSTANTS_FILE = ROOT / "constants.toml"      # the monitor's proven ranges (proofs/constants.toml)
ARMS = CONFIGS / "arms"
COMMANDS = CONFIGS / "commands"


def arm_file(name: str = "mpl_right") -> Path:
    """A shipped arm file by name (``configs/arms/NAME.toml``)."""
    return ARMS / f"{name}.toml"


def _resolve(given: str | Path, folder: Path, suffix: str) -> Path:
    p = Path(given)
    if p.exists():
        return p
    parts = p.parts
    if not p.is_absolute():
        if len(parts) == 1:                                   # "seated" or "seated.toml"
            cand = folder / (p.name if p.suffix else p.name + suffix)
            if cand.is_file():
                return cand
        if parts and parts[0] == "configs":                  # "configs/seated.toml", "configs/commands/x.csv"
            cand = CONFIGS.joinpath(*parts[1:])
            if cand.is_file():
                return cand
    return p


def resolve_setup(given: str | Path) -> Path:
    """The set-up file ``given`` names: itself if it exists, else the shipped one of that name."""
    return _resolve(given, CONFIGS, ".toml")


def resolve_commands(given: str | Path) -> Path:
    """The command script ``given`` names: itself if it exists, else the shipped one of that name."""
    return _resolve(given, COMMANDS, ".csv")


def setups() -> list[str]:
    """Names of the shipped set-ups (``seated``, ``lying``, ...)."""
    return sorted(p.stem for p in CONFIGS.glob("*.toml"))


def command_scripts() -> list[str]:
    """Names of the shipped command scripts."""
    return sorted(p.stem for p in COMMANDS.glob("*.csv"))
