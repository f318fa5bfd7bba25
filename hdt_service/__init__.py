"""hdt: a perception-first human digital twin for human-robot collaboration.

Which build is running: :func:`version_line` (``hdt --version``) and :func:`build_info` (written into
``hdt demo``'s ``summary.json``): the package version and, in a git checkout, the commit.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

__version__ = "0.1.0"

_REPO = Path(__file__).resolve().parents[1]


def package_version() -> str:
    """The installed distribution's version (``pyproject.toml``), else :data:`__version__`."""
    from importlib import metadata

    try:
        return metadata.version("hdt_service")
    except metadata.PackageNotFoundError:
        return __version__


def _git(*args: str) -> str | None:
    import subprocess

    try:
        out = subprocess.run(["git", "-C", str(_REPO), *args], capture_output=True, text=True, timeout=5, check=True)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip()


@cache
def git_commit() -> str | None:
    """Short commit of the checkout this package runs from, ``-dirty`` when tracked files changed; None if not one."""
    if not (_REPO / ".git").exists():
        return None
    commit = _git("rev-parse", "--short=12", "HEAD")
    if not commit:
        return None
    return commit + ("-dirty" if _git("status", "--porcelain", "--untracked-files=no") else "")


def build_info() -> dict[str, str | None]:
    """``{"version": ..., "commit": ...}`` (commit None outside a git checkout)."""
    return {"version": package_version(), "commit": git_commit()}


def version_line() -> str:
    """``hdt 0.1.0 (commit 1a2b3c4d5e6f)``, or ``hdt 0.1.0`` outside a git checkout."""
    commit = git_commit()
    return f"hdt {package_version()}" + (f" (commit {commit})" if commit else "")
