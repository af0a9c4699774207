"""`evaedge export` (issue 4)."""

from ._common import not_done


def export() -> None:
    """Not implemented yet (issue 4)."""
    not_done(4, "export")
