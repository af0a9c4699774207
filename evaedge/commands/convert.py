"""`evaedge convert` (issue 6)."""

from ._common import not_done


def convert() -> None:
    """Not implemented yet (issue 6)."""
    not_done(6, "convert")
