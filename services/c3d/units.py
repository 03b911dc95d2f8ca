"""POINT:UNITS to a factor that turns stored values into millimetres."""

from __future__ import annotations

from services.c3d.errors import UnknownUnits

# "mete" is "metres" cut to the 4 characters some systems (Peak Performance)
# allot to POINT:UNITS.
_TO_MM = {
    "mm": 1.0,
    "millimeter": 1.0,
    "millimeters": 1.0,
    "millimetre": 1.0,
    "millimetres": 1.0,
    "cm": 10.0,
    "centimeter": 10.0,
    "centimeters": 10.0,
    "centimetre": 10.0,
    "centimetres": 10.0,
    "m": 1000.0,
    "mete": 1000.0,
    "meter": 1000.0,
    "meters": 1000.0,
    "metre": 1000.0,
    "metres": 1000.0,
}

MISSING_UNITS_WARNING = "POINT:UNITS is empty or missing; read as millimetres"


def mm_per_unit(units: str | None) -> tuple[float, str | None]:
    """The factor to millimetres and a warning when the unit had to be assumed.

    Raises ``UnknownUnits`` for a unit that is declared but not a length we know:
    guessing would silently scale every indicator by the wrong factor.
    """
    name = (units or "").strip().casefold()
    if not name:
        return 1.0, MISSING_UNITS_WARNING
    try:
        return _TO_MM[name], None
    except KeyError:
        raise UnknownUnits(f"unknown POINT:UNITS {name!r} (expected mm, cm or m)") from None
