"""`evaedge inspect` (issue 4)."""

from ._common import not_done


def inspect() -> None:
    """Not implemented yet (issue 4)."""
    not_done(4, "inspect")
