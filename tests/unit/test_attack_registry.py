"""The attack registry (`deploy.attack.collect`): every module's ATTACKS, found without an edit
elsewhere; a name defined twice is refused."""

from __future__ import annotations

import sys
import types

import pytest

import deploy.attack as attack
from deploy.attack import forgery
from deploy.attack.__main__ import main


def test_the_forgeries_are_found() -> None:
    found = attack.collect()
    assert set(forgery.ATTACKS) <= set(found)
    assert {"forged-detections", "forged-summary", "forged-detections-and-summary"} <= set(found)


def test_a_new_module_is_collected_and_a_duplicate_refused(monkeypatch, tmp_path) -> None:
    (tmp_path / "extra.py").write_text(
        "async def probe(target):\n    '''a test attack'''\n\nATTACKS = {'probe': probe}\n"
    )
    monkeypatch.setattr(attack, "__path__", [*attack.__path__, str(tmp_path)])
    monkeypatch.delitem(sys.modules, "deploy.attack.extra", raising=False)
    assert "probe" in attack.collect()
    dup = types.ModuleType("deploy.attack.extra")
    dup.ATTACKS = {"forged-summary": forgery.forged_summary_attack}  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "deploy.attack.extra", dup)
    with pytest.raises(ValueError, match="defined twice"):
        attack.collect()


def test_the_command_lists_them(capsys) -> None:
    assert main(["--list"]) == 0
    assert "forged-detections-and-summary" in capsys.readouterr().out
