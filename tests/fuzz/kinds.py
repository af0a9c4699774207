"""The fuzz kinds: each names its seeds, its mutation and the check a forked child runs on one
mutated case. The harness knows nothing else about a kind.

A kind lives in its own module of this package, which calls `register(Kind(...))` on import; the
module is listed in KIND_MODULES (a new kind, e.g. the live-stream source: one module, one line
there). Case i of kind k is rebuilt alone from `case_rng(seed, k, i)`.
"""

from __future__ import annotations

import importlib
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

KIND_MODULES = ["fuzz.formats", "fuzz.bags", "fuzz.models", "fuzz.live"]


@dataclass(frozen=True)
class Outcome:
    kind: str
    detail: str = ""


@dataclass(frozen=True)
class Kind:
    """name: the table's row; make_seeds(folder, real) -> seed files; mutate(seed, out, rng) ->
    what it did; check(case, cli) -> Outcome, may raise (the child classifies exceptions: an
    EvaedgeError is `error` when it names the case, else `unnamed`; any other, `traceback`);
    preload(): imports done once before forking, so a timeout measures the case, not imports;
    suffix(seed) -> the case file's name ending (readers go by content, tools by the name)."""
    name: str
    make_seeds: Callable[[Path, bool], list[Path]]
    mutate: Callable[[Path, Path, np.random.Generator], str]
    check: Callable[[str, bool], Outcome]
    preload: Callable[[], None] = lambda: None
    suffix: Callable[[Path], str] = lambda seed: "".join(seed.suffixes[-1:])


KINDS: dict[str, Kind] = {}


def register(kind: Kind) -> Kind:
    if kind.name in KINDS:
        raise ValueError(f"fuzz kind {kind.name!r} registered twice")
    KINDS[kind.name] = kind
    return kind


def all_kinds() -> dict[str, Kind]:
    """Every registered kind, in registration order (imports KIND_MODULES)."""
    for module in KIND_MODULES:
        importlib.import_module(module)
    return KINDS


def case_rng(seed: int, kind: str, case: int) -> np.random.Generator:
    """The generator of one case: from (seed, the kind's name, case index) only."""
    return np.random.default_rng([seed, zlib.crc32(kind.encode()), case])


def error_outcome(path: str, exc: Exception) -> Outcome:
    """A clean refusal is `error` when its message starts with the case's name, else `unnamed`."""
    return Outcome("error" if str(exc).startswith(path) else "unnamed", str(exc)[:300])
