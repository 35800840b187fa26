"""policies.atomic: the one home of tmp-then-rename writes."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from policies.atomic import TMP_SUFFIX, write_atomic, write_text_atomic

ROOT = Path(__file__).resolve().parents[1]


def test_write_replaces_whole_file(tmp_path):
    path = tmp_path / "sub" / "result.json"
    write_text_atomic(path, "old")
    write_text_atomic(path, "new")
    assert path.read_text() == "new"
    assert sorted(p.name for p in path.parent.iterdir()) == ["result.json"]


def test_failed_write_keeps_old_file_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "result.json"
    write_text_atomic(path, "old")

    def half_then_crash(tmp: Path) -> None:
        tmp.write_text("ne")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        write_atomic(path, half_then_crash)
    assert path.read_text() == "old"
    assert not list(tmp_path.glob(f"*{TMP_SUFFIX}"))


def test_no_other_module_renames_files_by_hand():
    """Files are replaced through policies.atomic; policies/checkpoint.py swaps whole run
    folders (a directory rename, its own protocol)."""
    allowed = {"policies/atomic.py", "policies/checkpoint.py"}
    pattern = re.compile(r"os\.replace\(|\.replace\((?:out|path|target)\b|\.rename\(")
    offenders = [str(p.relative_to(ROOT)) for pkg in ("haf_drake", "policies", "controllers")
                 for p in (ROOT / pkg).rglob("*.py")
                 if str(p.relative_to(ROOT)) not in allowed and pattern.search(p.read_text())]
    assert offenders == []
