"""The one progress bar: shown on stderr unless disabled by flag or environment."""

from __future__ import annotations

import pytest

from optisim.progress import progress


def run_bar(**kwargs) -> None:
    for _ in progress(range(3), desc="stage", **kwargs):
        pass


def test_bar_is_drawn_on_stderr(capsys, monkeypatch):
    monkeypatch.delenv("TQDM_DISABLE", raising=False)
    run_bar()
    assert "stage" in capsys.readouterr().err


@pytest.mark.parametrize("value", ["1", "true"])
def test_tqdm_disable_hides_it(capsys, monkeypatch, value):
    monkeypatch.setenv("TQDM_DISABLE", value)
    run_bar()
    assert capsys.readouterr().err == ""


def test_enabled_false_hides_it(capsys, monkeypatch):
    monkeypatch.delenv("TQDM_DISABLE", raising=False)
    run_bar(enabled=False)
    assert capsys.readouterr().err == ""
