"""An FMU's variables as the master needs them (name, value reference, type,
causality, start), read once per FMU content and kept in a cache.

A structure unit of 449 lanes has 153 904 variables.  Its 30 MB of XML take
about 4 s to parse (``parse_variables``, a streaming parse); the table kept
in VARIABLES_CACHE under the file's SHA-256 is read in 0.25 s, the hash
included, because it is held as columns (a list of names, one of value
references, a code per type and causality): no Python object per variable
is made unless one is asked for (``VariableTable[i]``, iteration,
``by_name``).  Rows of tuples took 1.3 s (docs/performance.md).
"""
from __future__ import annotations

import hashlib
import json
import os
import tempfile
import zipfile
from collections.abc import Mapping, Sequence
from typing import NamedTuple
from xml.etree.ElementTree import iterparse

import numpy as np

from railquake.models.cache_dir import CACHE

TYPES = ("Real", "Integer", "Boolean", "String", "Enumeration")
CAUSALITIES = ("parameter", "calculatedParameter", "input", "output", "local", "independent")
# the variable tables of the FMUs loaded (read_variables), by content
VARIABLES_CACHE = CACHE / "variables"
_TABLE_FORMAT = 2  # 1: a row per variable (0.9-1.5 s to read a structure unit's)


class Variable(NamedTuple):
    """What the master needs of a ScalarVariable (fmpy's attribute names)."""

    name: str
    valueReference: int
    type: str  # Real, Integer, Boolean, String
    causality: str
    start: str | None  # as written in the XML (fmpy gives a string too)


class VariableTable(Sequence):
    """The variables of an FMU in the file's order, as columns; a Sequence
    of Variable (made on demand) with lookups by name (``index``,
    ``by_name``) and by causality and type (``names``)."""

    def __init__(self, names, refs, types, causalities, starts):
        """``types``, ``causalities``: per variable its index in TYPES and
        CAUSALITIES."""
        if not (len(names) == len(refs) == len(types) == len(causalities) == len(starts)):
            raise ValueError("the columns of a variable table differ in length")
        self._names, self._starts, self._refs_of = list(names), list(starts), list(refs)
        self.refs = np.asarray(refs, dtype=np.int64)
        self._types = np.asarray(types, dtype=np.uint8)
        self._caus = np.asarray(causalities, dtype=np.uint8)
        if len(self._types) and (self._types.max() >= len(TYPES)
                                 or self._caus.max() >= len(CAUSALITIES)):
            raise ValueError("a type or causality code out of range")
        self._at = dict(zip(self._names, range(len(self._names))))
        # the codes as Python ints too: a Variable made without numpy scalars
        self._type_of, self._caus_of = self._types.tolist(), self._caus.tolist()
        self.by_name = _ByName(self)

    def __len__(self) -> int:
        return len(self._names)

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[k] for k in range(*i.indices(len(self)))]
        return Variable(self._names[i], self._refs_of[i], TYPES[self._type_of[i]],
                        CAUSALITIES[self._caus_of[i]], self._starts[i])

    def __eq__(self, other) -> bool:
        if not isinstance(other, VariableTable):
            return NotImplemented
        return (self._names == other._names and self._starts == other._starts
                and np.array_equal(self.refs, other.refs)
                and np.array_equal(self._types, other._types)
                and np.array_equal(self._caus, other._caus))

    def index(self, name: str) -> int:
        """The position of the variable ``name`` (KeyError if none)."""
        return self._at[name]

    def references(self, names) -> np.ndarray:
        """The value references of ``names`` (uint32, in that order)."""
        at = self._at
        return self.refs[[at[n] for n in names]].astype(np.uint32)

    def names(self, causality=None, kind=None) -> list:
        """Names of the variables of a causality and type (None: any), in
        the file's order."""
        keep = np.ones(len(self), dtype=bool)
        if causality is not None:
            keep &= self._caus == CAUSALITIES.index(causality)
        if kind is not None:
            keep &= self._types == TYPES.index(kind)
        names = self._names
        return [names[i] for i in np.flatnonzero(keep).tolist()]

    def columns(self) -> dict:
        """The table as the cache keeps it (JSON; the codes as one string of
        digits each)."""
        return {"names": self._names, "refs": self.refs.tolist(),
                "types": _digits(self._types), "causalities": _digits(self._caus),
                "starts": self._starts}

    @classmethod
    def from_columns(cls, d: dict) -> "VariableTable":
        refs = d["refs"]
        if not all(type(r) is int for r in refs):
            raise ValueError("a value reference that is not an integer")
        return cls(d["names"], refs, _codes(d["types"]), _codes(d["causalities"]),
                   d["starts"])


def _digits(codes: np.ndarray) -> str:
    return (codes + ord("0")).astype(np.uint8).tobytes().decode("ascii")


def _codes(digits: str) -> np.ndarray:
    codes = np.frombuffer(digits.encode("ascii"), dtype=np.uint8) - ord("0")
    if len(codes) and codes.max() > 9:  # (a wrapped negative is > 9 too)
        raise ValueError("a code that is not a digit")
    return codes


class _ByName(Mapping):
    """A VariableTable as a mapping name -> Variable."""

    def __init__(self, table: VariableTable):
        self._t = table

    def __getitem__(self, name: str) -> Variable:
        return self._t[self._t.index(name)]

    def __contains__(self, name) -> bool:
        return name in self._t._at

    def __iter__(self):
        return iter(self._t._names)

    def __len__(self) -> int:
        return len(self._t)


def read_variables(path) -> tuple:
    """(guid, modelIdentifier, VariableTable) of an FMU's modelDescription,
    parsed once per FMU content and kept in VARIABLES_CACHE.  A cache entry
    that cannot be read is parsed anew; one that cannot be written is
    skipped (a killed writer leaves at most a stray ``*.tmp``)."""
    digest = _digest(path)
    cached = _cached_variables(digest)
    if cached is not None:
        return cached
    got = parse_variables(path)
    _store_variables(digest, got)
    return got


def keep_variables(path) -> None:
    """Parse and keep an FMU's variable table unless it is kept already: the
    master before it starts its workers, which would otherwise each parse
    it side by side after a build."""
    digest = _digest(path)
    if not _table_path(digest).is_file():
        _store_variables(digest, parse_variables(path))


def _table_path(digest: str):
    """Where the variable table of the FMU of this SHA-256 is kept."""
    return VARIABLES_CACHE / f"{digest}.json"


def _digest(path) -> str:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def _cached_variables(digest: str) -> tuple | None:
    try:
        with open(_table_path(digest)) as f:
            d = json.load(f)
        if d["format"] != _TABLE_FORMAT:
            return None
        return d["guid"], d["ident"], VariableTable.from_columns(d)
    except (OSError, ValueError, KeyError, TypeError, AttributeError, UnicodeError):
        return None


def _store_variables(digest: str, table: tuple) -> None:
    guid, ident, variables = table
    doc = {"format": _TABLE_FORMAT, "guid": guid, "ident": ident, **variables.columns()}
    try:
        VARIABLES_CACHE.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=VARIABLES_CACHE, suffix=".tmp")
        try:
            with os.fdopen(fd, "w") as f:
                json.dump(doc, f, separators=(",", ":"))
            os.replace(tmp, _table_path(digest))  # whole, or not at all
        except BaseException:
            os.unlink(tmp)
            raise
    except OSError:
        pass  # a cache that cannot be written: the next process parses again


def parse_variables(path) -> tuple:
    """(guid, modelIdentifier, VariableTable) parsed from an FMU's
    modelDescription.

    A streaming parse: fmpy's read_model_description builds and validates a
    full object model, about 3.5 kB per variable (a structure unit with
    201 lanes has 262 654 variables: 0.9 GB), where the master needs five
    attributes.  The units' conformance is checked with fmpy's reader in
    tests/test_fmus.py."""
    names, refs, types, caus, starts = [], [], [], [], []
    guid = ident = None
    with zipfile.ZipFile(path) as z, z.open("modelDescription.xml") as f:
        for event, el in iterparse(f, events=("start", "end")):
            if event == "start":
                if el.tag == "fmiModelDescription":
                    guid = el.get("guid")
                elif el.tag == "CoSimulation":
                    ident = el.get("modelIdentifier")
            elif el.tag == "ScalarVariable":
                typ = next(c for c in el if c.tag in TYPES)
                name, causality = el.get("name"), el.get("causality", "local")
                if causality not in CAUSALITIES:
                    raise ValueError(f"{path}: variable {name} has the causality "
                                     f"{causality!r}, not one of FMI 2.0's")
                names.append(name)
                refs.append(int(el.get("valueReference")))
                types.append(TYPES.index(typ.tag))
                caus.append(CAUSALITIES.index(causality))
                starts.append(typ.get("start"))
                el.clear()
    if guid is None or ident is None:
        raise ValueError(f"{path}: not an FMI 2.0 co-simulation FMU")
    return guid, ident, VariableTable(names, refs, types, caus, starts)
