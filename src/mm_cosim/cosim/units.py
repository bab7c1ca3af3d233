"""Linear unit conversion between connector units.

A unit string is a product of factors separated by ``.`` or ``*`` with ``/`` for division
and optional parentheses, exponents written ``m2``, ``m^2`` or ``s-1``: ``N.s/m``,
``N/(m.s)``, ``m/s2``, ``km/h``, ``rad/s``, ``deg``, ``rpm``, ``degC``. ``"1"`` or ``""``
is dimensionless. Each unit maps to SI exponents (kg, m, s, A, K, mol, cd, rad) with
``value_SI = factor * value + offset``; SSD ``ssc:Unit`` definitions take precedence.
Radians are kept as a dimension of their own so that rad/s and 1/s are not confused.
A side with no unit or ``"1"`` (the Block default, "not specified") connects to any unit
unchanged; two specified units must be convertible.
"""
from __future__ import annotations

import re
from functools import lru_cache

import numpy as np

_DIMS = 8  # kg m s A K mol cd rad


def _e(**kw) -> tuple[int, ...]:
    order = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")
    return tuple(kw.get(k, 0) for k in order)


# name -> (exponents, factor, offset)
_BASE: dict[str, tuple[tuple[int, ...], float, float]] = {
    "kg": (_e(kg=1), 1.0, 0.0), "g": (_e(kg=1), 1e-3, 0.0), "t": (_e(kg=1), 1e3, 0.0),
    "m": (_e(m=1), 1.0, 0.0), "s": (_e(s=1), 1.0, 0.0), "A": (_e(A=1), 1.0, 0.0),
    "K": (_e(K=1), 1.0, 0.0), "mol": (_e(mol=1), 1.0, 0.0), "cd": (_e(cd=1), 1.0, 0.0),
    "rad": (_e(rad=1), 1.0, 0.0), "deg": (_e(rad=1), np.pi / 180.0, 0.0),
    "rev": (_e(rad=1), 2 * np.pi, 0.0),
    "min": (_e(s=1), 60.0, 0.0), "h": (_e(s=1), 3600.0, 0.0),
    "N": (_e(kg=1, m=1, s=-2), 1.0, 0.0), "J": (_e(kg=1, m=2, s=-2), 1.0, 0.0),
    "W": (_e(kg=1, m=2, s=-3), 1.0, 0.0), "Pa": (_e(kg=1, m=-1, s=-2), 1.0, 0.0),
    "bar": (_e(kg=1, m=-1, s=-2), 1e5, 0.0), "Hz": (_e(s=-1), 1.0, 0.0),
    "V": (_e(kg=1, m=2, s=-3, A=-1), 1.0, 0.0), "Ohm": (_e(kg=1, m=2, s=-3, A=-2), 1.0, 0.0),
    "C": (_e(s=1, A=1), 1.0, 0.0), "L": (_e(m=3), 1e-3, 0.0),
    "rpm": (_e(rad=1, s=-1), 2 * np.pi / 60.0, 0.0),
    "degC": (_e(K=1), 1.0, 273.15), "%": (_e(), 0.01, 0.0), "1": (_e(), 1.0, 0.0),
}
_PREFIX = {"k": 1e3, "M": 1e6, "G": 1e9, "m": 1e-3, "u": 1e-6, "µ": 1e-6, "n": 1e-9, "c": 1e-2,
           "d": 1e-1}
_TOKEN = re.compile(r"\s*(\(|\)|/|\.|\*|[A-Za-zµ%]+(?:\^?-?\d+)?|\d+)")


class UnitError(ValueError):
    pass


def _atom(tok: str, defs: dict) -> tuple[np.ndarray, float, float]:
    if tok in defs:  # a defined name may contain any characters ("m/s", "N.m")
        u = defs[tok]
        return np.array(u.exponents, float), u.factor, u.offset
    m = re.fullmatch(r"([A-Za-zµ%]+)\^?(-?\d+)?", tok)
    if not m:
        if tok == "1":
            return np.zeros(_DIMS), 1.0, 0.0
        raise UnitError(f"bad unit token {tok!r}")
    name, p = m.group(1), int(m.group(2)) if m.group(2) else 1
    if name in defs:
        u = defs[name]
        e, f, o = np.array(u.exponents, float), u.factor, u.offset
    elif name in _BASE:
        e, f, o = _BASE[name]
        e = np.array(e, float)
    elif len(name) > 1 and name[0] in _PREFIX and name[1:] in _BASE and name[1:] not in ("degC", "%", "1"):
        e, f, o = _BASE[name[1:]]
        e, f = np.array(e, float), f * _PREFIX[name[0]]
    else:
        raise UnitError(f"unknown unit {name!r}")
    if p != 1 and o != 0.0:
        raise UnitError(f"unit {name!r} with an offset cannot take an exponent")
    return e * p, f ** p, o


def parse_unit(unit: str | None, defs: dict | None = None) -> tuple[tuple[float, ...], float, float]:
    """``unit`` -> (SI exponents, factor, offset); raises :class:`UnitError`."""
    return _parse(unit or "1", tuple(sorted((defs or {}).items())))


@lru_cache(maxsize=1024)
def _parse(unit: str, defs_items: tuple) -> tuple[tuple[float, ...], float, float]:
    defs = dict(defs_items)
    s = unit.strip()
    if s in ("", "1", "-"):
        return (0.0,) * _DIMS, 1.0, 0.0
    if s in defs or s in _BASE:  # offsets only make sense for a unit on its own
        e, f, o = _atom(s, defs)
        return tuple(e), f, o
    toks = _TOKEN.findall(s)
    if "".join(toks).replace(" ", "") != s.replace(" ", ""):
        raise UnitError(f"cannot parse unit {unit!r}")
    pos = 0

    def expr():  # term (('.'|'*'|'/') term)*
        nonlocal pos
        e, f = term()
        while pos < len(toks) and toks[pos] in (".", "*", "/"):
            op = toks[pos]
            pos += 1
            e2, f2 = term()
            if op == "/":
                e, f = e - e2, f / f2
            else:
                e, f = e + e2, f * f2
        return e, f

    def term():
        nonlocal pos
        if pos >= len(toks):
            raise UnitError(f"unexpected end of unit {unit!r}")
        t = toks[pos]
        pos += 1
        if t == "(":
            r = expr()
            if pos >= len(toks) or toks[pos] != ")":
                raise UnitError(f"unbalanced parentheses in {unit!r}")
            pos += 1
            return r
        e, f, o = _atom(t, defs)
        if o:
            raise UnitError(f"unit {t!r} with an offset inside a compound unit {unit!r}")
        return e, f

    e, f = expr()
    if pos != len(toks):
        raise UnitError(f"cannot parse unit {unit!r}")
    return tuple(e), f, 0.0


def check_unit(unit: str | None, defs: dict | None = None) -> None:
    """Raise :class:`UnitError` for a unit string that is not known (``"1"``, ``""`` or
    None are "unspecified" and fine)."""
    if (unit or "1") in ("1", "-"):
        return
    parse_unit(unit, defs)


def conversion(from_unit: str | None, to_unit: str | None, defs: dict | None = None, *,
               from_defs: dict | None = None, to_defs: dict | None = None,
               strict: bool = False) -> tuple[float, float]:
    """(factor, offset) with ``to_value = factor * from_value + offset``; raises
    :class:`UnitError` when the units are not convertible. ``from_defs``/``to_defs``
    (default ``defs``) are the definitions each side's unit is read with. ``strict``:
    also refuse two specified units that differ only by factor/offset (an SSD connector
    must declare its FMU variable's dimension and scale)."""
    if (from_unit or "1") == (to_unit or "1"):
        return 1.0, 0.0
    # "1" or no unit on either side means "not specified" (the Block default), not a
    # dimension to check: connecting it to anything passes values through unchanged
    if (from_unit or "1") in ("1", "-") or (to_unit or "1") in ("1", "-"):
        return 1.0, 0.0
    e1, f1, o1 = parse_unit(from_unit, from_defs if from_defs is not None else defs)
    e2, f2, o2 = parse_unit(to_unit, to_defs if to_defs is not None else defs)
    if strict and (not np.allclose(e1, e2) or not np.isclose(f1, f2) or not np.isclose(o1, o2)):
        raise UnitError(f"units {from_unit!r} and {to_unit!r} differ")
    if not np.allclose(e1, e2):
        raise UnitError(f"units {from_unit!r} and {to_unit!r} are not convertible")
    # si = f1*x + o1 = f2*y + o2
    return f1 / f2, (o1 - o2) / f2
