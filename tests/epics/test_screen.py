"""The shipped Phoebus screen uses only PVs the IOC serves."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import caproto
import pytest

from server.epics.ioc import StageIoc

SCREEN = Path(__file__).parents[2] / "server" / "epics" / "screens" / "microstage.bob"


def screen_pvs(prefix: str) -> set[str]:
    root = ET.parse(SCREEN).getroot()
    assert root.tag == "display"
    return {e.text.replace("$(P)", prefix) for e in root.iter("pv_name") if e.text}


def served(ioc: StageIoc, name: str) -> bool:
    """Whether the IOC answers ``name`` as caproto's server would look it up (record.FIELD)."""
    db = ioc.pvdb
    if name in db:
        return True
    _, record, field, _ = caproto.parse_record_field(name)
    if record not in db:
        return False
    return field in ("", "VAL") or field in db[record].fields


def test_every_pv_of_the_screen_is_served(ioc: StageIoc) -> None:
    names = screen_pvs(ioc.prefix)
    assert len(names) > 30
    missing = sorted(n for n in names if not served(ioc, n))
    assert missing == []


def test_the_lookup_tells_a_missing_pv(ioc: StageIoc) -> None:
    assert not served(ioc, f"{ioc.prefix}X.NOPE")
    assert not served(ioc, f"{ioc.prefix}DELTA")


@pytest.mark.parametrize("axis", ["X", "Y", "GAMMA"])
def test_the_screen_shows_every_axis(axis: str) -> None:
    names = screen_pvs("P:")
    assert {f"P:{axis}.VAL", f"P:{axis}.RBV", f"P:{axis}.DMOV", f"P:{axis}.STOP"} <= names
