"""Helpers for the CLI's refusal tests: one line, exit 2, nothing written, nothing touched."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest


def tree_digest(root: Path) -> dict[str, str]:
    """sha256 of every file under ``root`` (and the names of every folder), by relative path."""
    digest = {}
    for path in sorted(root.rglob("*")):
        key = str(path.relative_to(root))
        digest[key] = hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else "<dir>"
    return digest


@pytest.fixture
def assert_refused(cli, tmp_path):
    """Run the CLI on bad input inside ``tmp_path`` and check what a refusal must be:
    exit 2, exactly one stderr line naming each fragment, no traceback, and the folder's
    files byte for byte as before (nothing written, nothing removed). Returns the line."""

    def run(*args, fragments: tuple[str, ...] = (), code: int = 2) -> str:
        before = tree_digest(tmp_path)
        result = cli(*args)
        lines = [line for line in result.err.splitlines() if line.strip()]
        assert result.code == code, result
        assert len(lines) == 1, f"expected one line on stderr, got:\n{result.err}"
        assert "Traceback" not in result.err and "Error:" not in lines[0].split("error:")[0]
        for fragment in fragments:
            assert fragment in lines[0], f"{fragment!r} not in {lines[0]!r}"
        assert tree_digest(tmp_path) == before, "a refused command changed files"
        return lines[0]

    return run


@pytest.fixture
def user_folder(tmp_path) -> Path:
    """A folder of the user's own, with a file optisim must never delete."""
    folder = tmp_path / "mine"
    folder.mkdir()
    (folder / "notes.txt").write_text("my notes\n")
    return folder
