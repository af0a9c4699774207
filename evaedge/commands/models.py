"""`evaedge models` (issue 3)."""

from ._common import not_done


def models() -> None:
    """Not implemented yet (issue 3)."""
    not_done(3, "models")
