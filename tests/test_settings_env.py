"""Settings read from the environment as a deployment sets them."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from backend.settings import Settings


@pytest.mark.parametrize(("text", "block"), [("1", 1), ("4", 4), (" 4 ", 4)])
def test_rt_block_from_the_environment(monkeypatch: pytest.MonkeyPatch, text: str, block: int) -> None:
    monkeypatch.setenv("MYOSEEK_RT_BLOCK", text)
    assert Settings().rt_block == block


@pytest.mark.parametrize("text", ["3", "four", "-4"])
def test_rt_block_from_the_environment_is_still_checked(monkeypatch: pytest.MonkeyPatch, text: str) -> None:
    monkeypatch.setenv("MYOSEEK_RT_BLOCK", text)
    with pytest.raises(ValidationError):
        Settings()
