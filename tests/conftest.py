"""Shared fixtures live in tests/fixtures/<area>.py, one file per area; all are loaded here."""

import pathlib

pytest_plugins = sorted(
    f"fixtures.{p.stem}" for p in (pathlib.Path(__file__).parent / "fixtures").glob("*.py")
    if p.stem != "__init__")
